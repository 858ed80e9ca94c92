"""config layer (docs/architecture.md)."""
