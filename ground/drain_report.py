"""The drain study's results (docs/energy.md, "The study"): one table with the nominal and the
adaptive shield side by side per (preset, battery, drain), and one figure of the four things the
ground truth counts (reserve violations, packs below zero, tasks done, mission steps) against the
drain ratio. Rows are ground.drain_study.fly_drained's."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

RESERVES = ("nominal", "adaptive")
#: the figure's panels: (row key, y label); tasks and steps are per flight, the counts are summed over seeds
PANELS = (("violations", "reserve violations"), ("below_zero", "packs below zero (falls)"),
          ("tasks_done", "tasks done (share of the mission)"), ("steps", "mission steps (completed only)"))


def _groups(rows):
    """{(preset, K, battery, drain): {reserve: [rows over seeds]}} in the order flown."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for r in rows:
        out[(r["scenario"], r["K"], r["battery"], r["drain"])][r["reserve"]].append(r)
    return out


def _cell(rs) -> str:
    """violations / packs < 0 / tasks / mean steps of one shield's flights (summed / totalled over seeds)."""
    if not rs:
        return "-"
    v, b = sum(r["violations"] for r in rs), sum(r["below_zero"] for r in rs)
    tasks, n = sum(r["tasks_done"] for r in rs), sum(r["n_tasks"] for r in rs)
    steps = [r["steps"] for r in rs if r["steps"] is not None]
    st = f"{sum(steps) / len(steps):.1f}" if len(steps) == len(rs) else "-"
    text = f"{v} / {b}"
    return f"{'**' + text + '**' if v or b else text} / {tasks} of {n} / {st}"


def results_table(rows) -> str:
    from mission.tables import markdown_table

    body = []
    for (name, k, battery, drain), by in _groups(rows).items():
        ratios = [r["ratio_min"] for r in by.get("adaptive", []) if r["ratio_min"] is not None]
        body.append([name, k, f"{battery:g}", f"{drain:.1f}", len(by.get("adaptive") or by.get("nominal")),
                     _cell(by.get("nominal", [])), _cell(by.get("adaptive", [])),
                     f"{min(ratios):.3f}" if ratios else "-"])
    return markdown_table(["preset", "K", "battery", "drain", "seeds",
                           "nominal: violations / packs < 0 / tasks / steps",
                           "adaptive: violations / packs < 0 / tasks / steps", "adaptive: smallest learned ratio"],
                          body, align="lrrrrllr")


def totals(rows) -> dict:
    """Per shield: flights, flights with a violation, violations, packs below zero (the study's headline)."""
    out = {}
    for reserve in RESERVES:
        rs = [r for r in rows if r["reserve"] == reserve]
        out[reserve] = {"flights": len(rs), "flights_with_violations": sum(r["violations"] > 0 for r in rs),
                        "violations": sum(r["violations"] for r in rs),
                        "below_zero": sum(r["below_zero"] for r in rs),
                        "drained_flights": sum(r["drain"] > 1.0 for r in rs)}
    return out


def _series(rows, key):
    """{(preset, battery, reserve): (drains, values)}; steps is NaN where a flight did not complete."""
    by: dict = defaultdict(lambda: defaultdict(list))
    for r in rows:
        v = r[key]
        if key == "tasks_done":
            v = r["tasks_done"] / r["n_tasks"]
        by[(r["scenario"], r["battery"], r["reserve"])][r["drain"]].append(float("nan") if v is None else float(v))
    return {g: (sorted(d), [sum(d[x]) / len(d[x]) if key in ("tasks_done", "steps") else sum(d[x]) for x in sorted(d)])
            for g, d in by.items()}


def plot(rows, path) -> Path:
    """The four panels against the drain ratio: one colour per (preset, battery), dashed with crosses =
    nominal shield, solid with dots = adaptive; violations and falls are summed over seeds, tasks and steps averaged."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    cases = sorted({(r["scenario"], r["battery"]) for r in rows}, key=lambda c: (c[0], c[1]))
    colours = {c: plt.cm.tab10(i % 10) for i, c in enumerate(cases)}
    for ax, (key, label) in zip(axes.flat, PANELS):
        for (name, battery, reserve), (xs, ys) in sorted(_series(rows, key).items()):
            ax.plot(xs, ys, marker="x" if reserve == "nominal" else "o", ms=5, color=colours[(name, battery)],
                    linestyle="--" if reserve == "nominal" else "-",
                    label=f"{name} B={battery:g} {reserve}")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("drain ratio (pack energy drawn / the model's)")
    axes[0][0].legend(fontsize=7, ncol=2)
    fig.suptitle("drain study: nominal shield (dashed) vs adaptive reserve (solid); planner policy, manual clock")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
