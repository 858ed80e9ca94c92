"""trace layer (docs/architecture.md)."""
