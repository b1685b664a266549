"""The report page: one HTML file with its CSS inline and its pictures as base64 PNG, no
script, no font, no link that leaves the file (docs/report.md). Every string that comes
from a file goes through ``html.escape``."""
from __future__ import annotations

import html
import json
import math
import os
import time
from pathlib import Path

from mission import Scenario
from mission.errors import InputError

from .charts import data_uri, file_png, flight_picture, training_curves
from .sources import Holdings, find_holdings

LOOKED_FOR = ("a training run (metrics.csv), a bundle (manifest.json), a flight report (JSON with simulation, "
              "onboard and fleet) or decision logs (drone<k>.jsonl), a benchmark (bench.json) or a study (results.json)")

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;margin:2em auto;max-width:1100px;
color:#1b1b1b;line-height:1.45;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}
h3{margin-bottom:.3em} .muted{color:#666;font-size:.9em}
table{border-collapse:collapse;margin:.6em 0 1.2em} th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f2f2f2} td.n{text-align:right;font-variant-numeric:tabular-nums}
img{max-width:100%;border:1px solid #eee;margin:.4em 0} code{background:#f4f4f4;padding:0 .2em}
.ok{color:#116611;font-weight:bold} .bad{color:#a01010;font-weight:bold}
nav a{margin-right:1em}
"""


def e(x) -> str:
    return html.escape(str(x), quote=True)


def num(x, fmt: str = ".2f", none: str = "-") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return none
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, (int, float)):
        return format(x, fmt)
    return str(x)


def pct(x) -> str:
    return "-" if not isinstance(x, (int, float)) else f"{100 * x:.1f} %"


def _numeric(c) -> bool:
    """'12.5', '100.0 %', '1736, 1737', '3.2 ± 0.1', '2/2': right-aligned like numbers."""
    words = str(c).replace("%", " ").replace("±", " ").replace(",", " ").replace("/", " ").split()
    if not words:
        return False
    for w in words:
        try:
            float(w)
        except ValueError:
            return False
    return True


def table(headers: list[str], rows: list[list], cls: str = "") -> str:
    """Text left, numbers right (the first column is always a label)."""
    head = "".join(f"<th>{e(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f'<td class="{"n" if i and _numeric(c) else "t"}">{e(c)}</td>'
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f'<table class="{e(cls)}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def img(png: bytes | None, alt: str) -> str:
    return "" if png is None else f'<img src="{data_uri(png)}" alt="{e(alt)}">'


def verdict(ok) -> str:
    return '<span class="ok">yes</span>' if ok else '<span class="bad">no</span>'


def rel(h: Holdings, p: Path) -> str:
    try:
        r = p.relative_to(h.root)
        return "." if str(r) == "." else str(r)
    except ValueError:
        return str(p)


def at(h: Holdings, p: Path) -> str:
    """' in SUBFOLDER' for a heading, '' for the report's own folder."""
    r = rel(h, p)
    return "" if r == "." else f" in {r}"


# ---------------------------------------------------------------------------- sections
def scenario_section(scenarios: list[dict]) -> str:
    out = ["<h2 id=scenario>Scenario</h2>"]
    for d in scenarios:
        try:
            s = Scenario.from_dict(d)
            derived = [["battery", f"{s.battery:g} units = {s.battery_wh:.1f} Wh"], ["one step", f"{s.step_seconds:.2f} s"],
                       ["hover power", f"{s.hover_watts:.0f} W"]]
        except (InputError, TypeError, KeyError, ValueError):
            derived = []  # a scenario of another version: its own fields still say what it was
        cells = d.get("task_cells")
        rows = [["name", d.get("name", "?")], ["grid", f"{d.get('grid_size')} x {d.get('grid_size')}"],
                ["drones", d.get("n_drones")], ["tasks", d.get("n_tasks")],
                ["task cells", ", ".join(map(str, cells)) if cells else "random per mission"],
                ["task length", f"{d.get('min_task_length', '?')}..{d.get('task_length', '?')}" if d.get("random_lengths")
                 else d.get("task_length")],
                ["reward", d.get("reward_mode")], ["step cap", d.get("max_steps")]] + derived
        out.append(table(["field", "value"], rows))
    return "\n".join(out)


def eval_rows(ev: dict) -> list[list]:
    """The greedy policy, then every baseline the file holds (random, planner, and an optimum
    or bound where another step wrote one), so a new column shows without a code change."""
    guard = "" if ev.get("handovers") is None else f", {ev['handovers']} handed to the planner by the loop guard"
    rows = [[f"learned (greedy{guard})", pct(ev.get("success_rate")), num(ev.get("mean_steps")),
             num(ev.get("median_steps"), ".0f"), num(ev.get("mean_energy_used"), ".1f")]]
    alone = ev.get("networks_alone")
    if isinstance(alone, dict):  # runs before the loop guard have none
        rows.append(["learned, the networks alone", pct(alone.get("success_rate")), num(alone.get("mean_steps")),
                     num(alone.get("median_steps"), ".0f"), num(alone.get("mean_energy_used"), ".1f")])
    order = {"random": 0, "planner": 1, "optimal": 2, "optimum": 2, "bound": 3}
    for name, b in sorted((ev.get("baselines") or {}).items(), key=lambda kv: (order.get(kv[0], 9), kv[0])):
        if isinstance(b, dict):
            rows.append([name, pct(b.get("success_rate")), num(b.get("mean_steps")), num(b.get("median_steps"), ".0f"),
                         num(b.get("mean_energy_used"), ".1f")])
    return rows


def ratios_line(ev: dict) -> str:
    b = ev.get("baselines") or {}
    mine = ev.get("mean_steps")
    parts = []
    for name in ("planner", "optimal", "optimum", "bound"):
        ref = (b.get(name) or {}).get("mean_steps")
        if isinstance(mine, (int, float)) and isinstance(ref, (int, float)) and ref > 0:
            parts.append(f"{mine / ref:.3f}x the {name}'s mean steps")
    return f'<p>learned greedy policy: {e("; ".join(parts))}</p>' if parts else ""


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def run_section(h: Holdings) -> str:
    out = ["<h2 id=training>Training</h2>"]
    for r in h.runs:
        hyper = (r.config or {}).get("hyper", {})
        name = (r.config or {}).get("scenario", {}).get("name", r.dir.name)
        last = r.metrics[-1] if r.metrics else {}
        facts = [["run folder", rel(h, r.dir)], ["seed", hyper.get("seed", "-")],
                 ["episodes", last.get("episodes", "-")], ["environment steps", last.get("env_steps", "-")],
                 ["wall time", num(_float(last.get("wall_time_s")), ".0f") + " s"]]
        if r.eval:
            facts += [["stopped by", r.eval.get("stop", "-")],
                      ["policy evaluated", (r.eval.get("selected") or {}).get("policy", "-")]]
        out.append(f"<h3>{e(name)}{e(at(h, r.dir))}</h3>")
        out.append(table(["about the run", ""], facts))
        out.append(img(training_curves(r.metrics, (r.eval or {}).get("baselines"),
                                       f"{name}: training curves (lines: training windows with exploration; dots: greedy "
                                       "validation; levels: baselines on the held-out missions)"), "training curves"))
        if r.eval:
            out.append(f"<p>Greedy evaluation on {e(r.eval.get('missions', '?'))} held-out missions; every policy flies "
                       "the same missions.</p>")
            out.append(table(["policy", "success", "mean steps", "median steps", "energy used / drone"], eval_rows(r.eval),
                             "eval"))
            out.append(ratios_line(r.eval))
        else:
            out.append("<p>No eval.json: the run has not been evaluated (it may still be training).</p>")
    return "\n".join(out)


def bundle_section(h: Holdings) -> str:
    out = ["<h2 id=export>Export</h2>"]
    for d, m in h.bundles:
        par = m.get("parity") or {}
        net = m.get("network") or {}
        prov = m.get("provenance") or {}
        out.append(f"<h3>bundle{e(at(h, d) or ' (this folder)')}</h3>")
        out.append(f"<p>network {e(net.get('obs_size', '?'))}-{e('-'.join(map(str, net.get('hidden', []))))}-"
                   f"{e(net.get('n_actions', '?'))} {e(net.get('dtype', ''))}, {e(len(m.get('files', {})))} files hashed; "
                   f"trained {e(prov.get('env_steps', '?'))} environment steps (seed {e(prov.get('seed', '?'))}).</p>")
        if not par:
            out.append("<p>No parity record in the manifest.</p>")
            continue
        tol = par.get("tolerance") or {}
        out.append(f"<p>Parity against {e(par.get('source', 'the source network'))} on {e(par.get('states', '?'))} states "
                   f"({e(par.get('state_sampler', ''))}); tolerance max |dQ| {e(tol.get('max_abs_dq', '?'))}. "
                   f"Passed: {verdict(par.get('passed'))}</p>")
        rows = [[name, num(x.get("max_abs_dq"), ".3g"), x.get("argmax_checked", "-"), x.get("argmax_mismatch", "-"),
                 "yes" if x.get("passed") else "NO"] for name, x in (par.get("runtimes") or {}).items()]
        out.append(table(["runtime", "max |dQ|", "argmax checked", "argmax mismatches", "passed"], rows, "parity"))
        targets = {k: v for k, v in (m.get("targets") or {}).items() if isinstance(v, dict)}
        if targets:  # generated flight-controller targets (C, Lua), each with its own parity gate
            trows = []
            for name, t in targets.items():
                tp = t.get("parity") or {}
                agree = tp.get("argmax_agreement")
                trows.append([name, t.get("quant", "-"), ", ".join(map(str, t.get("drones", []))) or "-",
                              t.get("weight_bytes", "-"), tp.get("states", "-"), num(tp.get("max_abs_dq"), ".3g"),
                              pct(agree) if isinstance(agree, (int, float)) else "-", "yes" if tp.get("passed") else "NO"])
            out.append(table(["target", "weights", "drones", "weight bytes", "parity states", "max |dQ|",
                              "greedy agreement", "passed"], trows, "targets"))
    return "\n".join(out)


def flight_section(h: Holdings, scenarios: list[dict]) -> str:
    out = ["<h2 id=flight>Flight</h2>"]
    for f in h.flights:
        r = f.report
        out.append(f"<h3>{e(rel(h, f.path))}</h3>")
        scenario = next((s for s in scenarios if r and s.get("name") == r.get("scenario")), scenarios[0] if scenarios else None)
        if scenario is None and r and r.get("scenario"):
            scenario = _preset(r["scenario"])  # a flight folder alone: its scenario by name, if it is a preset
        if r:
            sim = r.get("simulation") or {}
            out.append(f"<p>Mission on {e(r.get('scenario'))} at {e(num(r.get('speed'), 'g'))}x"
                       f"{e(' with faults ' + r['faults']) if r.get('faults') else ''}: completed {verdict(r.get('completed'))}, "
                       f"{e(r.get('drones_home'))}/{e(r.get('n_drones'))} drones home, {e(r.get('reserve_violations'))} "
                       f"reserve violations, {e(num(r.get('wall_s'), '.1f'))} s wall. Steps within ±{e(r.get('step_tolerance'))} "
                       f"of the pure simulation: {verdict(r.get('steps_match'))}.</p>")
            energy = lambda xs: ", ".join(f"{v:.0f}" for v in xs) if isinstance(xs, list) else "-"  # noqa: E731
            rows = [["completed", r.get("completed"), sim.get("completed")],
                    ["steps", num(r.get("steps"), "d"), num(sim.get("steps"), "d")],
                    ["tasks done", f"{r.get('tasks_done')}/{r.get('n_tasks')}", f"{sim.get('tasks_done')}/{r.get('n_tasks')}"],
                    ["energy left (units)", energy(r.get("energy_left")), energy(sim.get("energy_left"))],
                    ["reserve violations", r.get("reserve_violations"), sim.get("reserve_violations")]]
            out.append(table(["", "fleet (ground truth)", "pure simulation"], rows, "flight"))
            ob = r.get("onboard") or []
            if ob:
                cols = ["drone", "phase", "reason", "steps_decided", "vetoes", "holds", "failsafes", "bad_frames", "battery_units"]
                out.append(table(["drone", "onboard phase", "reason", "steps", "vetoes", "holds", "failsafes", "bad frames",
                                  "battery (onboard view)"], [[o.get(c, "-") for c in cols] for o in ob]))
        else:
            out.append("<p>Decision logs only (no saved flight report beside them).</p>")
        out.append(img(flight_picture(f.logs, scenario), "flight picture"))
    return "\n".join(out)


def _preset(name: str) -> dict | None:
    from mission import presets

    try:
        return presets.get(str(name)).to_dict()
    except (InputError, KeyError, ValueError):
        return None


def _latency_rows(b: dict) -> list[list]:
    rows = []
    for name, x in b["runtimes"].items():
        for kind, v in x.items():
            if kind.startswith("decision_") and isinstance(v, dict) and "median_us" in v:
                rows.append([name, kind[len("decision_"):].replace("_", " "), num(v.get("median_us"), ".1f"),
                             num(v.get("p99_us"), ".1f")])
    return rows


def bench_section(h: Holdings) -> str:
    out = ["<h2 id=bench>Benchmark</h2>"]
    for d, b, png in h.benches:
        m = b.get("machine") or {}
        out.append(f"<h3>scenario {e(b.get('scenario'))}, network {e(b.get('network'))}{e(at(h, d))}</h3>")
        if m.get("summary"):
            out.append(f"<p>Measured on: {e(m['summary'])}.</p>")
        elif m.get("note"):  # a bench.json written before the machine was measured: say so beside its own words
            out.append(f"<p>Machine as that older bench.json described it (not measured): {e(m.get('cpu'))}, "
                       f"{e(m.get('note'))}.</p>")
        if b.get("protocol"):
            out.append(f"<p class=muted>Protocol: {e(b['protocol'])}.</p>")
        out.append(table(["runtime", "decision", "median µs", "p99 µs"], _latency_rows(b), "bench"))
        ratios = b.get("ratios_median") or {}
        if ratios:
            out.append("<p>Ratios of medians: " + e(", ".join(f"{k} {v:.2f}x" for k, v in ratios.items())) + "</p>")
        energy = [x for x in b.get("energy") or [] if isinstance(x, dict)]
        if energy:
            out.append(table(["companion computer", "decision on board ms", "energy / decision mJ", "inference / flight ppm",
                              "standing draw / hover"],
                             [[x.get("profile"), num(x.get("decision_ms_on_board"), ".3f"), num(x.get("energy_per_decision_mj"), ".3f"),
                               num(x.get("inference_over_flight_ppm"), ".2f"),
                               f"{num(x.get('standing_draw_share_of_hover_pct'), '.2f')} %"] for x in energy], "energy"))
        out.append(img(file_png(png) if png else None, "benchmark chart"))
    return "\n".join(out)


def _cell(v, rate: bool = False) -> str:
    """A study cell: mean ± std dicts, {success_rate, mean_steps} levels, numbers, or text."""
    if isinstance(v, dict) and "mean" in v:
        if rate:
            return f"{100 * v['mean']:.1f} ± {100 * v.get('std', 0):.1f} %"
        return f"{v['mean']:.2f} ± {v.get('std', 0):.2f}"
    if isinstance(v, dict) and "mean_steps" in v:
        bits = ([pct(v["success_rate"])] if "success_rate" in v else []) + [f"{num(v['mean_steps'])} steps"]
        return ("≥ " if v.get("kind") == "bound" else "") + ", ".join(bits)
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True) if v else "-"
    if isinstance(v, list):  # one value per seed, e.g. transitions until solved (None: never)
        return ", ".join("never" if x is None else num(x, ".3g") if isinstance(x, float) else str(x) for x in v) or "-"
    return num(v, ".3g") if isinstance(v, float) else str(v)


#: the study table's columns first in this order, with these labels; any other key a row has
#: (another step may add one) follows under its own name
STUDY_COLUMNS = {"variant": "variant", "scenario": "scenario", "reward_mode": "reward",
                 "success": "learned success", "steps": "learned steps",
                 "solved_at": "solved after (transitions, per seed)", "train_window_success": "training-window success",
                 "random": "random", "planner": "planner", "optimum": "optimum (≥: lower bound)",
                 "energy_used": "energy used / drone", "train_wall_s": "training s", "claim": "paper's claim"}
RATE_COLUMNS = {"success", "train_window_success"}


def study_section(h: Holdings) -> str:
    out = ["<h2 id=study>Study</h2>"]
    for d, doc, pngs in h.studies:
        out.append(f"<h3>{e(doc.get('title', doc.get('study', '')))}{e(at(h, d))}</h3>")
        budget = " or ".join(([f"{doc['env_steps_per_run']} collected transitions"] if doc.get("env_steps_per_run") else [])
                             + ([f"{num(doc['budget_s_per_run'], 'g')} s"] if doc.get("budget_s_per_run") else [])) or "?"
        out.append(f"<p>{e(doc.get('seeds', '?'))} seed(s) per variant, {e(budget)} of "
                   f"training per run, {e(doc.get('eval_missions', '?'))} held-out missions; learned success and steps "
                   "are the greedy policy's, mean ± std over seeds; random and planner fly the same missions.</p>")
        rows = doc.get("rows") or []
        present = {k for r in rows for k in r}
        keys = [k for k in STUDY_COLUMNS if k in present]
        for r in rows:
            keys += [k for k in r if k not in keys and k != "hyper_changes"]
        out.append(table([STUDY_COLUMNS.get(k, k.replace("_", " ")) for k in keys],
                         [[_cell(r.get(k, "-"), k in RATE_COLUMNS) for k in keys] for r in rows], "study"))
        for p in pngs:
            out.append(img(file_png(p), p.name))
    return "\n".join(out)


def machine_rows(m: dict) -> list[list]:
    mem = m.get("memory_total_mb")
    load = m.get("loadavg")
    libs = m.get("libraries") or {}
    rows = [["CPU", m.get("cpu") or "unknown"], ["cores (usable)", f"{m.get('cores')} ({m.get('cores_usable')})"],
            ["memory", f"{mem / 1024:.1f} GiB" if isinstance(mem, (int, float)) else "unknown"],
            ["OS", m.get("os", "-")], ["Python", m.get("python", "-")]]
    if load:
        rows.append(["load average (1, 5, 15 min)", ", ".join(f"{x:.2f}" for x in load)])
    rows += [[name, v] for name, v in libs.items() if v]
    if m.get("unavailable"):
        rows.append(["not measurable here", ", ".join(m["unavailable"])])
    return rows


def machine_section(h: Holdings) -> str:
    out = ["<h2 id=machine>Machine</h2>",
           "<p>Measured by modn on the host when the files were written (bench/machine.py), not assumed.</p>"]
    for d, m in h.machines:
        out.append(f"<h3>machine.json{e(at(h, d))}</h3>")
        out.append(table(["fact", "measured"], machine_rows(m), "machine"))
    return "\n".join(out)


# ---------------------------------------------------------------------------- the page
def _scenarios(h: Holdings) -> list[dict]:
    seen, out = set(), []
    cands = [c.get("scenario") for c in h.configs] + [m.get("scenario") for _, m in h.bundles]
    for s in cands:
        if isinstance(s, dict):
            key = json.dumps(s, sort_keys=True)
            if key not in seen:
                seen.add(key)
                out.append(s)
    return out


def build_page(folder) -> str:
    h = find_holdings(folder)
    if h.empty():
        raise InputError(f"{folder} holds nothing to report: looked for {LOOKED_FOR}")
    scen = _scenarios(h)
    parts, nav = [], []
    for anchor, label, present, make in (
            ("scenario", "Scenario", bool(scen), lambda: scenario_section(scen)),
            ("training", "Training", bool(h.runs), lambda: run_section(h)),
            ("export", "Export", bool(h.bundles), lambda: bundle_section(h)),
            ("flight", "Flight", bool(h.flights), lambda: flight_section(h, scen)),
            ("bench", "Benchmark", bool(h.benches), lambda: bench_section(h)),
            ("study", "Study", bool(h.studies), lambda: study_section(h)),
            ("machine", "Machine", bool(h.machines), lambda: machine_section(h))):
        if present:
            parts.append(make())
            nav.append(f'<a href="#{anchor}">{label}</a>')
    title = f"modn report: {h.root.resolve().name}"
    return ("<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
            '<meta name=viewport content="width=device-width, initial-scale=1">'
            f"<title>{e(title)}</title><style>{CSS}</style></head><body>"
            f"<h1>{e(title)}</h1><p class=muted>{e(str(h.root))}; written {e(time.strftime('%Y-%m-%d %H:%M:%S %Z'))} "
            "from the files in this folder.</p>"
            f"<nav>{''.join(nav)}</nav>\n" + "\n".join(parts) + "\n</body></html>\n")


def write_report(folder, out: str | os.PathLike | None = None) -> Path:
    """Build the page, then write it in one step (a temporary file renamed over), so a
    refused folder or a failed chart leaves no half page behind."""
    page = build_page(folder)
    path = Path(out) if out is not None else Path(folder) / "report.html"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, path)
    return path
