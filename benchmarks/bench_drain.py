"""The drain study: drain ratio x battery x preset (K = 4 to 26), adaptive vs nominal reserve.

    heavy .venv/bin/python benchmarks/bench_drain.py --out docs/energy_drain.jsonl

(`modn reproduce drain --out DIR` runs the same sweep and also writes the table and the figure.)

One JSON line per flight (ground.drain_study.fly_drained), then a markdown table per preset.
The flights run on the manual clock (load-independent: the same numbers on an idle or a busy
machine); the wall time column is the only load-dependent number.
"""
from __future__ import annotations

import argparse
import json
import sys

from ground.drain_study import CASES, DRAINS, sweep
from mission.tables import markdown_table


def table(rows: list[dict]) -> str:
    headers = ["preset", "K", "battery", "drain", "reserve", "violations", "packs < 0", "tasks", "steps", "least left",
               "parked with work"]
    body = [[r["scenario"], r["K"], f"{r['battery']:g}", f"{r['drain']:g}", r["reserve"], r["violations"],
             r["below_zero"], f"{r['tasks_done']}/{r['n_tasks']}", "-" if r["steps"] is None else f"{r['steps']:.1f}",
             f"{r['min_left']:.1f}", r["parked_with_work"]] for r in rows]
    return markdown_table(headers, body, align="lrrrl" + "r" * 6)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="append one JSON line per flight here")
    p.add_argument("--quick", action="store_true", help="paper-fixed only")
    args = p.parse_args(argv)
    cases = CASES[:2] if args.quick else CASES
    rows = []
    for r in sweep(cases, DRAINS):
        rows.append(r)
        line = json.dumps(r)
        print(line, file=sys.stderr, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
