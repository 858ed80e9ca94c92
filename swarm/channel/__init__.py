"""channel layer (docs/architecture.md)."""
