"""Draw one flight from its logs folder (`modn fly --logs DIR`): each drone's path on the grid
with the task cells, its battery against its return reserve over time, and task progress."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("logs", metavar="DIR", help="a `modn fly --logs` folder (mission.json and drone{k}.jsonl)")
    p.add_argument("--out", default=None, metavar="FILE.png", help="PNG to write (default: DIR/flight.png)")


def run(args) -> int:
    from pathlib import Path

    from ground.plot_flight import plot_flight

    out = plot_flight(args.logs, args.out or Path(args.logs) / "flight.png")
    print(f"wrote {out}")
    return 0
