"""The paper's equations as pure numpy functions, below every node (docs/model.md)."""
