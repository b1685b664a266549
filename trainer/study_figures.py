"""Figures of a reproduced study, drawn from its results.json alone (docs/reproduction.md):

* ``NAME-variants.png`` (NAME: the directory holding results.json): learned greedy success and steps per variant (mean ± std over seeds,
  the bars cut where the quantity ends: success at 0 and 100 %, steps at 1),
  random play and the planner on the same missions beside each bar — the paper's bar figures;
* ``NAME-steps-vs-K.png``: mean steps against fleet size K (the density study);
* ``NAME-vs-N.png``: individual against shared reward, success and steps against grid size N
  (the reward study, or the grid study alone); ``NAME-vs-K.png`` the same against K on 5x5 (the
  reward study's density half).
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

from mission.errors import InputError


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def load_results(path: str | os.PathLike) -> dict:
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a study's results.json ({exc})") from None
    if not isinstance(doc, dict) or "rows" not in doc or "study" not in doc:
        raise InputError(f"{path}: not a study's results.json (no study or rows)")
    return doc


# What each plotted quantity can take: an error bar of mean ± std is cut at these ends, since
# with 3 seeds a spread of 99, 40 and 100 % would otherwise draw success above 100 %, and steps
# on a log axis below one step (every mission takes at least one).
_RANGE = {"success": (0.0, 100.0), "steps": (1.0, float("inf"))}


def spread_bars(values: list[dict], key: str, scale: float) -> tuple[list[float], list[list[float]]]:
    """Means and the (below, above) error-bar lengths of ``values`` (each a {"mean", "std"}),
    mean ± std cut to the range ``key`` can take."""
    low, high = _RANGE[key]
    means = [scale * v["mean"] for v in values]
    stds = [scale * v["std"] for v in values]
    below = [m - max(low, m - s) for m, s in zip(means, stds)]
    above = [min(high, m + s) - m for m, s in zip(means, stds)]
    return means, [below, above]


def _budget(doc: dict) -> str:
    from .studies import budget_text

    return f"{doc['seeds']} seed(s), {budget_text(doc)} per run, {doc['eval_missions']} test missions"


def variants_figure(doc: dict, out: Path, prefix: str) -> Path:
    plt = _plt()
    rows = doc["rows"]
    x = range(len(rows))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.7 * len(rows) + 2), 6.5), sharex=True)
    for ax, key, base_key, scale, label in ((axes[0], "success", "success_rate", 100, "greedy success (%)"),
                                            (axes[1], "steps", "mean_steps", 1, "mean steps (failed = cap)")):
        means, bars = spread_bars([r[key] for r in rows], key, scale)
        ax.bar(x, means, yerr=bars, color="tab:blue", alpha=0.8, capsize=3, label="modn (mean ± std over seeds)")
        ax.plot(x, [scale * r["random"][base_key] for r in rows], "v", color="tab:red", label="random play")
        ax.plot(x, [scale * r["planner"][base_key] for r in rows], "^", color="tab:green", label="planner")
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[1].set_yscale("log")
    axes[1].set_xticks(list(x), [r["variant"] for r in rows], rotation=45, ha="right")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{doc['title']}\n{_budget(doc)}", fontsize=9)
    fig.tight_layout()
    path = out / f"{prefix}-variants.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _by_number(rows: list[dict], letter: str) -> dict[str, list[tuple[int, dict]]]:
    """'K=4' / 'N=6 shared' -> {reward_mode: [(number, row), ...]} sorted by number."""
    out: dict[str, list[tuple[int, dict]]] = {}
    for r in rows:
        m = re.match(rf"{letter}=(\d+)", r["variant"])
        if m:
            out.setdefault(r["reward_mode"], []).append((int(m.group(1)), r))
    return {k: sorted(v, key=lambda t: t[0]) for k, v in out.items()}


def against_figure(doc: dict, out: Path, letter: str, name: str, xlabel: str) -> Path | None:
    series = _by_number(doc["rows"], letter)
    if not series:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, base_key, scale, label in ((axes[0], "success", "success_rate", 100, "greedy success (%)"),
                                            (axes[1], "steps", "mean_steps", 1, "mean steps (failed = cap)")):
        for mode, points in series.items():
            ns = [n for n, _ in points]
            means, bars = spread_bars([r[key] for _, r in points], key, scale)
            ax.errorbar(ns, means, yerr=bars, marker="o", capsize=3, label=f"modn, {mode} reward")
        first = next(iter(series.values()))
        ns = [n for n, _ in first]
        ax.plot(ns, [scale * r["random"][base_key] for _, r in first], "v--", color="tab:red", label="random play")
        ax.plot(ns, [scale * r["planner"][base_key] for _, r in first], "^--", color="tab:green", label="planner")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.set_xticks(ns)
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{doc['title']} ({_budget(doc)})", fontsize=9)
    fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_prefix(path: str | os.PathLike) -> str:
    """Figures are named after the study's directory (DIR/results.json -> DIR's name), so two
    parts of one study (e.g. its psi and f groups in two directories) do not overwrite each other."""
    p = Path(path)
    return p.name if p.is_dir() else (p.parent.name if p.name == "results.json" else p.stem)


def render(results: list[str | os.PathLike], out: str | os.PathLike) -> list[Path]:
    """Every figure the given results.json files support, into ``out``."""
    docs = [(load_results(r), figure_prefix(r)) for r in results]  # all read before anything is drawn
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    made = []
    for doc, prefix in docs:
        made.append(variants_figure(doc, out, prefix))
        if doc["study"] == "density":
            made.append(against_figure(doc, out, "K", f"{prefix}-steps-vs-K.png", "fleet size K (drones)"))
        if doc["study"] == "reward":
            made.append(against_figure(doc, out, "K", f"{prefix}-vs-K.png", "tasks = drones K on 5x5"))
        if doc["study"] in ("reward", "grid"):
            made.append(against_figure(doc, out, "N", f"{prefix}-vs-N.png", "grid size N"))
    return [m for m in made if m is not None]
