"""Shared pieces with no single owner: scenarios, protocol, trace, analysis and the CLI."""
