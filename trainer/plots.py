"""Training curves in the style of the paper's figures: success rate and mean execution
steps per window of training episodes, with random play and the planner drawn as
horizontal lines (their levels on the run's held-out missions, from eval.json)."""
from __future__ import annotations

import json
import os
from pathlib import Path

from mission.errors import InputError

from .durable import atomic_write
from .metrics import read_metrics


def _floats(rows: list[dict], key: str) -> list[float]:
    return [float(r[key]) if r[key] != "" else float("nan") for r in rows]


def load_run(run_dir: str | os.PathLike) -> dict:
    run = Path(run_dir)
    if not (run / "metrics.csv").is_file():
        raise InputError(f"{run_dir} is not a training run (no metrics.csv)")
    rows = read_metrics(run / "metrics.csv")
    config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    ev = json.loads((run / "eval.json").read_text()) if (run / "eval.json").is_file() else None
    scenario = config.get("scenario", {})
    label = f"{scenario.get('name', run.name)} / {scenario.get('reward_mode', '?')} (seed {config.get('hyper', {}).get('seed', '?')})"
    return {"dir": run, "rows": rows, "eval": ev, "label": label}


def plot_runs(run_dirs: list[str], out: str | os.PathLike, title: str | None = None, labels: list[str] | None = None) -> Path:
    """Two panels (success rate, mean steps) over training episodes; one curve per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [load_run(d) for d in run_dirs]
    if labels:
        if len(labels) != len(runs):
            raise InputError(f"--label given {len(labels)} times for {len(runs)} runs")
        for r, lab in zip(runs, labels):
            r["label"] = lab
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    drawn_baselines = set()
    for i, r in enumerate(runs):
        color = f"C{i}"
        ep = [int(row["episodes"]) for row in r["rows"]]
        ax_s.plot(ep, _floats(r["rows"], "success_rate"), color=color, label=r["label"])
        ax_t.plot(ep, _floats(r["rows"], "mean_steps"), color=color, label=r["label"])
        greedy = [(e, s, t) for e, s, t in zip(ep, _floats(r["rows"], "greedy_success_rate"),
                                                _floats(r["rows"], "greedy_mean_steps")) if s == s]
        if greedy:
            ax_s.plot([g[0] for g in greedy], [g[1] for g in greedy], "o", ms=3, color=color, alpha=0.6)
            ax_t.plot([g[0] for g in greedy], [g[2] for g in greedy], "o", ms=3, color=color, alpha=0.6)
        ev = r["eval"]
        key = r["dir"] if ev is None else json.dumps(ev["baselines"], sort_keys=True)
        if ev is not None and key not in drawn_baselines:  # one pair of lines per distinct mission set
            drawn_baselines.add(key)
            for name, style in (("random", ":"), ("planner", "--")):
                b = ev["baselines"][name]
                suffix = "" if len(runs) == 1 else f" ({r['label'].split(' (')[0]})"
                # one run: grey/black levels; several: each run's own colour, so levels are not confused
                line_color = ("grey" if name == "random" else "black") if len(runs) == 1 else color
                ax_s.axhline(b["success_rate"], color=line_color, ls=style, lw=1, alpha=0.8, label=f"{name}{suffix}")
                ax_t.axhline(b["mean_steps"], color=line_color, ls=style, lw=1, alpha=0.8, label=f"{name}{suffix}")
    ax_s.set(xlabel="training episodes", ylabel="success rate (window)", ylim=(-0.02, 1.02))
    ax_t.set(xlabel="training episodes", ylabel="average execution steps (window)", yscale="log")
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3)
    ax_t.legend(fontsize=7, loc="upper right")
    fig.suptitle((title or "training curves") + "\nlines: training windows; dots: greedy validation; "
                 "dotted: random play; dashed: planner", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--out must be a .png file, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    finally:
        plt.close(fig)
    return out
