"""`modn reproduce drain --out DIR [--quick] [--seeds N]`: the drain study (docs/energy.md, "The
study"): drain ratio x battery x preset (K = 4, 10, 26), the nominal shield beside the adaptive
reserve, every flight the planner on the manual clock (ground/drain_study.py; load-independent).

Writes DIR/results.jsonl (one line per flight), results.json (the rows and the totals),
results.md (the side-by-side table) and drain.png (violations, packs below zero, tasks done and
steps against the drain). The training study's flags do not apply and are refused by name."""
from __future__ import annotations

import json
from pathlib import Path

from mission.errors import InputError

#: `modn reproduce`'s training flags and their defaults: any other value means the user meant a training study
TRAINING_FLAGS = {"--budget": ("budget", None), "--steps": ("steps", None), "--missions": ("missions", None),
                  "--grid": ("grid", []), "--workers": ("workers", None), "--address": ("address", None),
                  "--reuse": ("reuse", []), "--finished-only": ("finished_only", False), "--only": ("only", None),
                  "--set": ("set", [])}


def _check(args) -> tuple[tuple, tuple, tuple]:
    """(cases, drains, seeds) from the flags, before anything is flown or written."""
    from ground.drain_study import CASES, DRAINS, QUICK_CASES, QUICK_DRAINS

    from modn.output_paths import check_output_dir

    given = [flag for flag, (dest, default) in TRAINING_FLAGS.items() if getattr(args, dest, default) != default]
    if given:
        raise InputError(f"{', '.join(given)}: a training study's flag; the drain study flies the planner "
                         "(no training): it takes --quick, --seeds and --out")
    seeds = 1 if args.seeds is None else args.seeds
    if not 1 <= seeds <= 100:
        raise InputError(f"--seeds must be in [1, 100] for the drain study, got {seeds}")
    check_output_dir(args.out, "--out")
    if args.quick:
        return QUICK_CASES, QUICK_DRAINS, tuple(range(seeds))
    return CASES, DRAINS, tuple(range(seeds))


def run(args) -> int:
    from ground.drain_report import plot, results_table, totals
    from ground.drain_study import sweep

    cases, drains, seeds = _check(args)
    n = len(cases) * len(drains) * len(seeds) * 2
    rows = []
    from tqdm import tqdm

    with tqdm(total=n, desc="drain study", unit="flight", disable=args.no_progress) as bar:
        for r in sweep(cases, drains, seeds=seeds):
            rows.append(r)
            bar.set_postfix_str(f"{r['scenario']} B={r['battery']:g} drain {r['drain']:g} {r['reserve']}")
            bar.update()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = results_table(rows)
    doc = {"study": "drain", "quick": bool(args.quick), "seeds": list(seeds), "drains": list(drains),
           "cases": [list(c) for c in cases], "totals": totals(rows), "rows": rows}
    _write(out / "results.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    _write(out / "results.json", json.dumps(doc, indent=2) + "\n")
    _write(out / "results.md", f"# Drain study{' (quick)' if args.quick else ''}\n\n{table}\n")
    plot(rows, out / "drain.png")
    t = doc["totals"]
    print(table)
    print(f"nominal: {t['nominal']['flights_with_violations']} of {t['nominal']['flights']} flights with violations, "
          f"{t['nominal']['below_zero']} packs below zero; adaptive: {t['adaptive']['flights_with_violations']} of "
          f"{t['adaptive']['flights']}, {t['adaptive']['below_zero']} below zero")
    print(f"wrote {out}/results.md, results.json, results.jsonl and drain.png")
    return 0


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
