"""The flight picture: each drone's path on the grid with the task cells, its battery against
its return reserve over time, and the task progress (docs/onboard.md, "Flight picture").

Read from a `modn fly --logs DIR` folder: ``mission.json`` (the scenario and the task cells)
and every ``drone{k}.jsonl`` decision log (each decision's cells, batteries and remaining
units, and the summary's shield margin). matplotlib: base station only.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mission.errors import InputError
from mission.missions import read_mission_file


def _read_log(path: Path) -> tuple[list[dict], dict | None]:
    decisions, summary = [], None
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            raise InputError(f"{path}: line {n} is not JSON") from None
        if "summary" in rec:
            summary = rec["summary"]
        elif "step" in rec and "state" in rec:
            decisions.append(rec)
    return decisions, summary


def load_flight(folder) -> dict:
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder of flight logs (`modn fly --logs DIR` writes one)")
    mission = folder / "mission.json"
    if not mission.exists():
        raise InputError(f"{folder} has no mission.json: not a `modn fly --logs` folder")
    s, missions = read_mission_file(mission)
    logs = sorted(folder.glob("drone*.jsonl"), key=lambda p: int(p.stem[5:]) if p.stem[5:].isdigit() else 0)
    if not logs:
        raise InputError(f"{folder} has no drone{{k}}.jsonl decision logs")
    drones = []
    for p in logs:
        k = int(p.stem[5:])
        decisions, summary = _read_log(p)
        drones.append({"drone": k, "decisions": decisions, "summary": summary})
    return {"scenario": s, "task_xy": missions.task_xy[0], "lengths": missions.lengths[0], "drones": drones}


def plot_flight(folder, out) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = load_flight(folder)
    s = f["scenario"]
    n = s.grid_size
    table = s.return_energy_table
    fig, (ax_grid, ax_bat, ax_task) = plt.subplots(1, 3, figsize=(16, 5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    # the grid: x to the right, y downwards (grid +y = south, docs/mavlink.md)
    for i in range(n + 1):
        ax_grid.axhline(i - 0.5, color="0.85", lw=0.8)
        ax_grid.axvline(i - 0.5, color="0.85", lw=0.8)
    for (x, y), length in zip(f["task_xy"], f["lengths"]):
        ax_grid.add_patch(plt.Rectangle((x - 0.45, y - 0.45), 0.9, 0.9, color="tab:orange", alpha=0.3))
        ax_grid.text(x, y - 0.3, f"task {int(length)}", ha="center", fontsize=8)
    bx, by = s.base_xy
    ax_grid.add_patch(plt.Rectangle((bx - 0.45, by - 0.45), 0.9, 0.9, color="tab:green", alpha=0.3))
    ax_grid.text(bx, by - 0.3, "base", ha="center", fontsize=8)
    t_all, remaining = [], []
    for d in f["drones"]:
        k, recs = d["drone"], d["decisions"]
        c = colors[k % len(colors)]
        if not recs:
            continue
        pos = np.array([r["state"]["pos"][k] for r in recs], float)
        off = (k - (len(f["drones"]) - 1) / 2) * 0.08  # side by side where paths overlap
        ax_grid.plot(pos[:, 0] + off, pos[:, 1] + off, "-o", color=c, ms=3, label=f"drone {k}")
        t = np.array([r["t"] for r in recs])
        battery = np.array([r["state"]["battery"][k] for r in recs])
        margin = (d["summary"] or {}).get("shield_margin") or 0.0
        reserve = np.array([table[int(p[0]) * n + int(p[1])] for p in pos]) + margin
        ax_bat.plot(t, battery, color=c, label=f"drone {k} battery")
        ax_bat.plot(t, reserve, "--", color=c, alpha=0.7, label=f"drone {k} return reserve + margin")
        t_all.append(t)
        remaining.append(np.array([sum(r["state"]["remaining"]) for r in recs]))
    ax_grid.set_xlim(-0.5, n - 0.5)
    ax_grid.set_ylim(n - 0.5, -0.5)
    ax_grid.set_aspect("equal")
    ax_grid.set_title(f"{s.name}: paths on the {n}x{n} grid")
    ax_grid.legend(fontsize=7, loc="lower left")
    ax_bat.set_xlabel("simulated time (s)")
    ax_bat.set_ylabel("energy (units)")
    ax_bat.set_title("battery against the return reserve")
    ax_bat.legend(fontsize=6)
    for k, (t, r) in enumerate(zip(t_all, remaining)):
        ax_task.step(t, r, where="post", color=colors[f["drones"][k]["drone"] % len(colors)],
                     label=f"as drone {f['drones'][k]['drone']} saw it")
    ax_task.set_xlabel("simulated time (s)")
    ax_task.set_ylabel("task units left")
    ax_task.set_ylim(bottom=0)
    ax_task.set_title("task progress")
    ax_task.legend(fontsize=7)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    try:
        fig.savefig(tmp, format="png", dpi=110)
        tmp.replace(out)  # never a half-written picture
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"--out {out}: cannot write ({exc.strerror})") from None
    finally:
        plt.close(fig)
    return out
