"""Checkpoint -> self-describing bundle: manifest, weights, ONNX graphs and parity checks (docs/export.md)."""
