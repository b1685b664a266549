"""Render the reproduction's figures from studies' results.json files (docs/reproduction.md):
success and steps per variant, steps against fleet size K (density), individual against shared
reward against grid size N (reward, grid) and against K (reward); with --tables, the claim tables. Reads results.json only, so it runs on the
summaries committed in docs/reproduction/ without the training runs."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("results", nargs="+", metavar="RESULTS", help="a study's results.json (or its directory)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the PNG files")
    p.add_argument("--tables", action="store_true",
                   help="also print one claim table per study (paper's number, random, planner, modn, verdict)")


def run(args) -> int:
    from trainer.study_figures import render

    for path in render(args.results, args.out):
        print(f"wrote {path}")
    if args.tables:
        from trainer.claim_tables import claim_table
        from trainer.study_figures import load_results

        for r in args.results:
            doc = load_results(r)
            changes = " ".join(doc.get("scenario_changes") or [])  # e.g. the reach segment: two tables of one study
            print(f"\n### {doc['title']}{f' ({changes})' if changes else ''}\n")
            print(claim_table(doc))
    return 0
