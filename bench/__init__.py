"""Inference latency and energy of exported bundles: host runtimes, emulated Cortex-M, power profiles (docs/bench.md)."""
