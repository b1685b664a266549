"""Ground-side harnesses: fly a mission on one machine (the simulated fleet and K companions
or a scripted pilot) and judge it against the fleet's ground truth (docs/architecture.md)."""
