"""The page's pictures, drawn from the files with matplotlib and inlined as base64 PNG
(docs/report.md, "Self-contained"): training curves from metrics.csv and the flight from the
drones' own decision logs."""
from __future__ import annotations

import base64
import io
import math
from pathlib import Path

from mission.grid import DISPLACEMENT, Action, cell_xy


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    _pyplot().close(fig)
    return buf.getvalue()


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def file_png(path: Path) -> bytes | None:
    """A PNG file's bytes if it is one (checked by its signature), else None."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    return data if data.startswith(b"\x89PNG\r\n\x1a\n") else None


def _floats(rows: list[dict], key: str) -> list[float]:
    out = []
    for r in rows:
        try:
            out.append(float(r.get(key, "")))
        except (TypeError, ValueError):
            out.append(math.nan)
    return out


def training_curves(metrics: list[dict], baselines: dict | None, title: str) -> bytes | None:
    """Success rate and mean steps per training window (lines), greedy validation (dots),
    and every baseline of eval.json as a horizontal level (random, planner, optimum...)."""
    if not metrics or "episodes" not in metrics[0]:
        return None
    plt = _pyplot()
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 3.8))
    ep = _floats(metrics, "episodes")
    ax_s.plot(ep, _floats(metrics, "success_rate"), color="C0", label="training window")
    ax_t.plot(ep, _floats(metrics, "mean_steps"), color="C0", label="training window")
    gs, gt = _floats(metrics, "greedy_success_rate"), _floats(metrics, "greedy_mean_steps")
    pts = [(e, s, t) for e, s, t in zip(ep, gs, gt) if not math.isnan(s)]
    if pts:
        ax_s.plot([p[0] for p in pts], [p[1] for p in pts], "o", ms=4, color="C1", label="greedy validation")
        ax_t.plot([p[0] for p in pts], [p[2] for p in pts], "o", ms=4, color="C1", label="greedy validation")
    styles = [":", "--", "-.", (0, (1, 3)), (0, (5, 1))]
    for i, (name, b) in enumerate(sorted((baselines or {}).items())):
        if not isinstance(b, dict) or "mean_steps" not in b:
            continue
        color, ls = f"C{i + 2}", styles[i % len(styles)]
        if "success_rate" in b:
            ax_s.axhline(b["success_rate"], color=color, ls=ls, lw=1.2, label=f"{name} (held-out)")
        ax_t.axhline(b["mean_steps"], color=color, ls=ls, lw=1.2, label=f"{name} (held-out)")
    ax_s.set(xlabel="training episodes", ylabel="success rate", ylim=(-0.02, 1.05))
    ax_t.set(xlabel="training episodes", ylabel="mean steps per mission (log)", yscale="log")
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3)
    ax_t.legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def _own_path(lines: list[dict], n: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]], bool]:
    """(cells the drone decided from, in step order, then the cell its last action led to;
    cells where it executed a task; whether it then flew home on its own, the 'return'
    phase). Positions are its own view: state.pos[drone]."""
    path, executed_at = [], []
    returned = any(line.get("phase") == "return" for line in lines)
    last = None
    for line in lines:
        if "step" not in line or "state" not in line:
            continue
        k = line.get("drone", 0)
        try:
            x, y = (int(v) for v in line["state"]["pos"][k])
        except (KeyError, IndexError, TypeError, ValueError):
            continue
        path.append((x, y))
        last = (x, y, line.get("executed"))
        if line.get("executed") == int(Action.EXECUTE):
            executed_at.append((x, y))
    if last is not None and isinstance(last[2], int) and 0 <= last[2] < len(DISPLACEMENT):
        dx, dy = DISPLACEMENT[last[2]]
        path.append((min(max(last[0] + int(dx), 0), n - 1), min(max(last[1] + int(dy), 0), n - 1)))
    return path, executed_at, returned


def flight_picture(logs: dict[int, list[dict]], scenario: dict | None) -> bytes | None:
    """The grid, the base, fixed task cells when the scenario has them, and each drone's path
    through the cells it decided from, as its own decision log recorded them."""
    if not scenario or "grid_size" not in scenario:
        return None
    n = int(scenario["grid_size"])
    paths = {k: _own_path(lines, n) for k, lines in sorted(logs.items())}
    if not any(p for p, _, _ in paths.values()):
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    for i in range(n + 1):
        ax.axhline(i - 0.5, color="#ccc", lw=0.8)
        ax.axvline(i - 0.5, color="#ccc", lw=0.8)
    bx, by = n - 1, n - 1  # the base station is the corner cell (N-1, N-1) (mission/scenario.py)
    ax.plot([bx], [by], marker="s", ms=22, color="#444", alpha=0.25, ls="none", label="base")
    for c in scenario.get("task_cells") or []:
        tx, ty = cell_xy(int(c), n)
        ax.plot([tx], [ty], marker="*", ms=20, color="gold", mec="black", ls="none",
                label="task" if c == scenario["task_cells"][0] else None)
    for k, (path, execs, returned) in paths.items():
        if not path:
            continue
        off = (k - (len(paths) - 1) / 2) * 0.08  # side by side when drones share a cell
        xs, ys = [p[0] + off for p in path], [p[1] + off for p in path]
        ax.plot(xs, ys, "-o", color=f"C{k}", ms=4, lw=2, alpha=0.85, label=f"drone {k} ({len(path) - 1} moves)")
        for (x0, y0), (x1, y1) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
            if (x0, y0) != (x1, y1):
                ax.annotate("", (x1, y1), (x0, y0), arrowprops=dict(arrowstyle="->", color=f"C{k}", lw=1.5))
        if returned and path[-1] != (bx, by):
            ax.plot([xs[-1], bx + off], [ys[-1], by + off], ls=":", color=f"C{k}", lw=1.5)
        if execs:
            ax.plot([e[0] + off for e in execs], [e[1] + off for e in execs], "x", color=f"C{k}", ms=10, mew=2)
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(n - 0.5, -0.5)  # y grows downwards: UP is dy = -1 (mission/grid.py)
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    ax.set_xlabel("x (cell)")
    ax.set_ylabel("y (cell)")
    ax.set_aspect("equal")
    ax.set_title("the flight as each drone decided it\n(x: executed a task; dotted: flew home after the last task)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), markerscale=0.6, labelspacing=1.2)
    fig.tight_layout()
    return figure_png(fig)
