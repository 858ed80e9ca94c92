"""Shared pieces with no single owner: scenarios, protocol, trace, analysis and the CLI."""

__version__ = "0.1.0"
