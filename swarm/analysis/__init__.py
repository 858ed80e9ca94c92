"""analysis layer (docs/architecture.md)."""
