"""Write DIR/report.html: one self-contained page (no network, no script, pictures inline) of
whatever DIR holds: a training run, a demo folder, a bundle, a benchmark or a study. It shows
the scenario, the training curves, the greedy evaluation beside random play, the planner and
any optimum or bound the files hold, the export's parity, the flight's ground truth and
picture, and the benchmark chart (docs/report.md). A folder holding none of these is refused.
"""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("dir", metavar="DIR", help="a folder written by modn train, demo, export, fly --json, bench --out or reproduce")
    p.add_argument("--out", default=None, metavar="FILE", help="where to write the page (default: DIR/report.html)")


def run(args) -> int:
    from pathlib import Path

    from mission.errors import InputError
    from report import write_report

    if args.out is not None and not Path(args.out).parent.is_dir():
        raise InputError(f"--out {args.out}: folder {Path(args.out).parent} does not exist")
    print(write_report(args.dir, args.out))
    return 0
