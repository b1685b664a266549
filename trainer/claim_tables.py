"""One Markdown table per claim of the paper, from a study's results.json (docs/reproduction.md):
the paper's number, random play, the planner, modn's mean ± std over seeds, and a verdict.

The paper reports its numbers as a training-window success rate (with exploration at 0.15)
read off its figures; the verdict here judges modn's *greedy* success on held-out missions
(the stricter number) against the paper's level. A verdict is only as strong as the budget
it was reached at, so a claim not met reads "not met at this budget", not "contradicted",
unless the learned policy was compared at the paper's budget.
"""
from __future__ import annotations

import re

from mission.tables import markdown_table

from .studies import solved_text, variant_text

#: study -> [(variant pattern, paper's number, success threshold or None, kind)]
#: kind: "at least" (modn's greedy success >= threshold), "below" (the paper's exception:
#: it reports less than threshold), "worse than individual" (shared vs individual at one N)
CLAIMS: dict[str, list[tuple[str, str, float | None, str]]] = {
    "length-location": [
        (r"^paper-fixed$", "~80 % or more", 0.8, "at least"),
        (r"^paper-random-len$", "~80 %", 0.8, "at least"),
        (r"^paper-random-loc$", "below 80 % (the exception)", 0.8, "below"),
        (r"^paper-random$", "~80 %", 0.8, "at least"),
    ],
    "density": [
        (r"^K=10$", "nearly 100 %", 0.95, "at least"),
        (r"^K=\d+$", "rises with K (steps fall)", None, "trend"),
    ],
    "grid": [(r"^N=\d+$", "close to 100 %", 0.95, "at least")],
    "reward": [
        (r"^N=\d+ individual$", "close to 100 %", 0.95, "at least"),
        (r"^N=\d+ shared$", "drops drastically as N grows, steps near the cap", None, "worse than individual"),
        (r"^K=\d+ individual$", "success like shared, fewer steps", None, "trend"),
        (r"^K=\d+ shared$", "success like individual, more steps (most at K = 6, 8)", None, "worse than individual"),
    ],
    "parameter": [
        (r"^psi=(1|10)$", "stands out with the other of psi = 1, 10; 10 chosen (most stable)", None, "trend"),
        (r"^psi=\d+$", "behind psi = 1 and 10", None, "trend"),
        (r"^f=\d+$", "all similar; 8000 chosen", None, "trend"),
        (r"^cutoff=", "0.15 chosen", None, "trend"),
    ],
}


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _spread(ms: dict, scale: float, fmt: str, unit: str = "") -> str:
    """'mean ± std', or 'mean (1 seed)': a single seed has no spread to show."""
    if len(ms.get("values", [])) == 1:
        return f"{format(scale * ms['mean'], fmt)}{unit} (1 seed)"
    return f"{format(scale * ms['mean'], fmt)} ± {format(scale * ms['std'], fmt)}{unit}"


def _verdict(kind: str, threshold: float | None, row: dict, rows: dict[str, dict]) -> str:
    s = row["success"]["mean"]
    if kind == "at least":
        return "met" if s >= threshold else "not met at this budget"
    if kind == "below":
        return "modn better than the paper (>= 80 %)" if s >= threshold else "same (below 80 %)"
    if kind == "worse than individual":
        twin = rows.get(row["variant"].replace("shared", "individual"))
        if twin is None:
            return "no individual run to compare"
        gap = twin["success"]["mean"] - s
        if gap > 0.05:
            return f"shared below individual by {100 * gap:.0f} points"
        if twin["steps"]["mean"] < 0.9 * row["steps"]["mean"]:
            return "same success, shared needs more steps"
        return "no gap at this budget"
    return "see text"


def claim_table(doc: dict) -> str:
    rows = {r["variant"]: r for r in doc["rows"]}
    claims = CLAIMS.get(doc["study"], [])
    headers = ["variant", "paper's number", "random play", "planner", "modn greedy success", "modn greedy steps",
               "modn solved after (transitions)", "modn training-window success", "verdict"]
    table_rows = []
    for r in doc["rows"]:
        claim = next(((num, thr, kind) for pat, num, thr, kind in claims if re.search(pat, r["variant"])),
                     (r.get("claim") or "-", None, "trend"))
        num, thr, kind = claim
        w = r["train_window_success"]
        window = "-" if w["mean"] != w["mean"] else _spread(w, 100, ".0f", " %")
        table_rows.append([variant_text(r, doc), num,
                      f"{_pct(r['random']['success_rate'])}, {r['random']['mean_steps']:.0f} steps",
                      f"{_pct(r['planner']['success_rate'])}, {r['planner']['mean_steps']:.1f} steps",
                      _spread(r["success"], 100, ".0f", " %"), _spread(r["steps"], 1, ".1f"), solved_text(r),
                      window, _verdict(kind, thr, r, rows)])
    return markdown_table(headers, table_rows, align="ll" + "r" * 6 + "l") + "\n"
