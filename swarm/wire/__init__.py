"""wire layer (docs/architecture.md)."""
