"""The paper's five studies (docs/mission.md, "Presets") as data, and the runner that trains them and writes
a results table (Markdown + JSON) and plots.

Every variant trains with the ``fast`` profile (``wide`` for the length-location study's random task cells) plus the variant's own change (the
paper's profile needs days here), for a budget per run (wall-clock seconds, or collected
transitions, which make the results independent of the machine) and several seeds.
Each (variant, seed) training is a task (trainer/study_task.py) run here or on Ray workers
(trainer/distributed.py). A run that already finished (its eval.json exists) is reused,
so an interrupted study picks up where it stopped.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mission import Scenario, presets
from mission.errors import InputError
from mission.tables import markdown_table

from .hyper import PROFILES
from .durable import atomic_write_text
from .evaluate import networks_alone
from .run import Budget, write_json
from .run_reuse import training_scenario
from .study_task import RunSpec


@dataclass(frozen=True)
class Variant:
    name: str
    scenario: Scenario
    hyper_changes: dict = field(default_factory=dict)
    claim: str = ""
    profile: str | None = None  # None: `fast` for fixed task cells, `wide` for random ones


def _profile(v: Variant) -> str:
    return v.profile or ("fast" if v.scenario.task_cells is not None else "wide")


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    variants: tuple[Variant, ...]
    groups: tuple[tuple[str, tuple[str, ...]], ...] = ()  # plot name -> variant names overlaid


def _p(name: str, reward: str = "individual") -> Scenario:
    return presets.get(name).replace(reward_mode=reward)


def _parameter() -> Study:
    v = [Variant(f"psi={x}", _p("paper-fixed"), {"psi": x}, "paper uses psi = 10") for x in (1, 2, 5, 10)]
    v += [Variant(f"f={x}", _p("paper-fixed"), {"target_sync": x}, "paper uses f = 8000") for x in (500, 1000, 2000, 4000, 8000)]
    v += [Variant(f"cutoff={x}", _p("paper-fixed"), {"eps_floor": x}, "paper uses cut-off 0.15") for x in (0.05, 0.15, 0.3)]
    groups = (("psi", tuple(x.name for x in v[:4])), ("f", tuple(x.name for x in v[4:9])),
              ("cutoff", tuple(x.name for x in v[9:])))
    return Study("parameter", "Parameter study, 5x5, K = 4, fixed cells, length 5", tuple(v), groups)


def _length_location() -> Study:
    names = {"paper-fixed": "fixed cells, fixed length", "paper-random-len": "fixed cells, random length",
             "paper-random-loc": "random cells, fixed length", "paper-random": "random cells, random length"}
    v = tuple(Variant(n, _p(n), {}, ">= 80 % success" + (" (the paper's exception)" if n == "paper-random-loc" else ""))
              for n in names)
    return Study("length-location", "Length / location study, 5x5, K = 4", v, (("all", tuple(names)),))


#: the studies over fleet size (density, grid, reward) train every variant with `fast`: one profile
#: over K and N keeps each sweep a sweep of K or N alone, and `wide`'s 128-wide networks cost 2.4x
#: per transition at K = 10 and about 10x at K = 26 (docs/trainer.md, "Profiles")
FLEET_PROFILE = "fast"


def _density() -> Study:
    v = tuple(Variant(f"K={k}", _p(f"density-{k}"), {}, "near 100 % success at K = 10" if k == 10 else "",
                      FLEET_PROFILE) for k in (2, 4, 6, 8, 10))
    return Study("density", "Task density, 5x5, random cells and lengths", v, (("all", tuple(x.name for x in v)),))


def _grid() -> Study:
    v = tuple(Variant(f"N={n}", _p(f"grid-{n}"), {}, "individual reward stays near 100 %", FLEET_PROFILE)
              for n in (5, 6, 7, 8))
    return Study("grid", "Grid size, random cells and lengths, (N, K) = (5,10) (6,15) (7,20) (8,26)", v,
                 (("all", tuple(x.name for x in v)),))


def _reward() -> Study:
    v, groups = [], []
    for label, preset in [(f"K={k}", f"density-{k}") for k in (2, 4, 6, 8, 10)] + \
                         [(f"N={n}", f"grid-{n}") for n in (5, 6, 7, 8)]:
        pair = []
        for reward in ("individual", "shared"):
            claim = ("stays near 100 %" if reward == "individual" else "collapses as N grows, more steps") \
                if label.startswith("N=") else ""
            v.append(Variant(f"{label} {reward}", _p(preset, reward), {}, claim, FLEET_PROFILE))
            pair.append(v[-1].name)
        groups.append((label.replace("=", ""), tuple(pair)))
    return Study("reward", "Individual vs shared reward on the density and grid studies", tuple(v), tuple(groups))


STUDIES = {s.name: s for s in (_parameter(), _length_location(), _density(), _grid(), _reward())}


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _check_reusable(run_dir: Path, scenario: Scenario) -> None:
    """A finished or interrupted run is reused only if it trained this very scenario."""
    try:
        trained = Scenario.from_dict(json.loads((run_dir / "config.json").read_text())["scenario"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{run_dir}: cannot read the scenario of the earlier run ({exc}); move it away or use another --out")
    # a run copied from the same scenario under another preset's name is this study's run
    before = training_scenario(trained.to_dict())
    diff = sorted(k for k, v in training_scenario(scenario.to_dict()).items() if before.get(k) != v)
    if diff:
        raise InputError(f"{run_dir} holds a run of another scenario (differs in {', '.join(diff)}); "
                         "use another --out or move it away")


#: periodic validations of a run with a --steps budget (a time-budgeted run validates every 10 s)
VALIDATIONS_PER_RUN = 12


def plan_runs(study: Study, out: Path, seeds: int, budget: Budget, eval_missions: int) -> list[RunSpec]:
    """Every (variant, seed) training of a study as a task; the variant fixes the reward mode."""
    specs = []
    for v in study.variants:
        profile = _profile(v)
        for seed in range(seeds):
            hyper = dataclasses.replace(PROFILES[profile], seed=seed, eval_missions=min(eval_missions, 100),
                                        final_eval_missions=eval_missions, **v.hyper_changes)
            if budget.env_steps is not None:  # validate by transitions: the result must not depend on speed
                hyper = dataclasses.replace(hyper, eval_every_steps=max(1, budget.env_steps // VALIDATIONS_PER_RUN))
            run_dir = (out / "runs" / _safe(v.name) / f"seed{seed}").resolve()
            specs.append(RunSpec(study.name, v.name, seed, str(run_dir), v.scenario, hyper, budget))
    return specs


def run_study(study: Study, out: str | os.PathLike, seeds: int, budget_s: float | None, eval_missions: int,
              progress: bool = True, log=print, scenario_changes: tuple[str, ...] | list[str] = (),
              steps: int | None = None, runner=None, reuse: list[Path] | tuple = (), finished_only: bool = False) -> dict:
    """Train what is not trained yet (on ``runner``: this process by default, or Ray workers,
    trainer/distributed.py), then gather every run into results.json, results.md and plots.
    A training equal to a finished one (here or in a ``reuse`` study directory) is copied, and
    equal trainings within the study train once (trainer/run_reuse.py). With ``finished_only``
    nothing trains: the finished runs are gathered, each row with the seeds it holds."""
    from .distributed import SerialRunner
    from .run_reuse import copy_run, finished_runs, spec_key

    out = Path(out)
    budget = Budget(time_s=budget_s, env_steps=steps)
    specs = plan_runs(study, out, seeds, budget, eval_missions)
    for spec in specs:  # refuse a directory of another scenario before training anything
        if (Path(spec.run_dir) / "config.json").is_file():
            _check_reusable(Path(spec.run_dir), spec.scenario)
    out.mkdir(parents=True, exist_ok=True)
    todo = [s for s in specs if not (Path(s.run_dir) / "eval.json").is_file()]
    for spec in specs:
        if spec not in todo:
            trained = _run_budget(Path(spec.run_dir))
            other = f" (trained with {trained}, not this study's budget)" \
                if trained is not None and trained != dataclasses.asdict(budget) else ""
            log(f"[{study.name}] {spec.label}: done before, reusing {spec.run_dir}{other}")
    todo, later = _same_trainings(study, todo, finished_runs([out, *reuse]), copy_run, spec_key, log)
    if finished_only:
        for spec in todo + [copy for _, copy in later]:
            log(f"[{study.name}] {spec.label}: not finished, left out (--finished-only)")
        todo, later = [], []
        specs = [s for s in specs if (Path(s.run_dir) / "eval.json").is_file()]
        if not specs:
            raise InputError(f"{out}: no finished run of this study to gather")
    runner = runner or SerialRunner(progress)
    for n, (spec, result) in enumerate(runner.run(todo), 1):
        ev = {**result["eval"], **networks_alone(result["eval"])}
        retried = f", attempt {result['attempts']}" if result["attempts"] > 1 else ""
        log(f"[{study.name}] {n}/{len(todo)} {spec.label} ({spec.scenario.reward_mode}): greedy "
            f"{100 * ev['success_rate']:.0f} % / {ev['mean_steps']:.1f} steps, {ev['env_steps']} env steps, "
            f"{ev['wall_time_s']:.0f} s ({result['cpu_s']:.0f} CPU s) on {result['host']}{retried}")
    for source, spec in later:
        copy_run(Path(source.run_dir), Path(spec.run_dir))
        log(f"[{study.name}] {spec.label}: the same training as {source.label}, copied")
    rows = []
    for v in study.variants:
        dirs = [Path(s.run_dir) for s in specs if s.variant == v.name]
        if not dirs:  # --finished-only: a variant with no finished seed has no row
            continue
        evals = [json.loads((d / "eval.json").read_text()) for d in dirs]
        rows.append(_row(v, evals, [_last_window_success(d) for d in dirs], [_first_solved(d) for d in dirs],
                         [_run_budget(d) for d in dirs]))
    doc = {"study": study.name, "title": study.title, "seeds": seeds, "budget_s_per_run": budget_s,
           "env_steps_per_run": steps, "scenario_changes": list(scenario_changes),
           "eval_missions": eval_missions, "profiles": {k: PROFILES[k].to_dict() for k in ("fast", "wide")}, "rows": rows}
    write_json(out / "results.json", doc)
    atomic_write_text(out / "results.md", results_markdown(doc))
    _plots(study, out)
    return doc


def _same_trainings(study: Study, todo: list[RunSpec], finished: dict, copy_run, spec_key, log):
    """Split the runs to train into: copied now from an equal finished run, trained, and copied
    after training from an equal run of this study (returned as (source, copy) pairs)."""
    train, later, first = [], [], {}
    for spec in todo:
        key, fresh = spec_key(spec), not Path(spec.run_dir).exists()  # an interrupted run resumes
        if fresh and key in finished:
            copy_run(finished[key], Path(spec.run_dir))
            log(f"[{study.name}] {spec.label}: the same training as {finished[key]}, copied")
        elif fresh and key in first:
            later.append((first[key], spec))
        else:
            first.setdefault(key, spec)
            train.append(spec)
    return train, later


def budget_text(doc: dict) -> str:
    """'120 s', '20000 collected transitions' or both, of a results.json."""
    parts = []
    if doc.get("env_steps_per_run") is not None:
        parts.append(f"{doc['env_steps_per_run']} collected transitions")
    if doc.get("budget_s_per_run") is not None:
        parts.append(f"{doc['budget_s_per_run']:g} s")
    return " or ".join(parts) + (" (whichever came first)" if len(parts) > 1 else "")


def _mean_std(values: list[float]) -> dict:
    a = np.asarray(values, float)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if len(a) > 1 else 0.0, "values": a.tolist()}


def _last_window_success(run_dir: Path) -> float:
    """The paper's own metric: success rate in the last window of training episodes (with exploration)."""
    from .metrics import read_metrics

    rows = [r for r in read_metrics(run_dir / "metrics.csv") if r["success_rate"] != ""]
    return float(rows[-1]["success_rate"]) if rows else float("nan")


#: a run counts as solved at its first greedy validation with at least this success
SOLVED_SUCCESS = 0.95


def _first_solved(run_dir: Path) -> int | None:
    """Collected transitions at the first greedy validation with >= SOLVED_SUCCESS, or None:
    how fast a setting learns, which a saturated final success cannot show."""
    from .metrics import read_metrics

    for r in read_metrics(run_dir / "metrics.csv"):
        if r.get("greedy_success_rate", "") != "" and float(r["greedy_success_rate"]) >= SOLVED_SUCCESS:
            return int(float(r["env_steps"]))
    return None


def _run_budget(run_dir: Path) -> dict | None:
    """The budget a run was trained with, from its config.json (None for runs from before it was recorded)."""
    try:
        return json.loads((run_dir / "config.json").read_text()).get("budget")
    except (OSError, ValueError):
        return None


def _row(v: Variant, evals: list[dict], windows: list[float], solved_at: list[int | None],
         budgets: list[dict | None] | None = None) -> dict:
    b = evals[0]["baselines"]
    own = [networks_alone(e) for e in evals]  # a study measures the learner, not the planner's rescue
    return {"variant": v.name, "scenario": v.scenario.name, "reward_mode": v.scenario.reward_mode,
            "hyper_changes": v.hyper_changes, "claim": v.claim, "profile": _profile(v),
            "success": _mean_std([e["success_rate"] for e in own]),
            "steps": _mean_std([e["mean_steps"] for e in own]),
            "seeds": len(evals),
            "budgets": budgets or [None] * len(evals),  # per seed, as trained (a run kept from an earlier budget shows)
            "train_window_success": _mean_std(windows),
            "solved_at": solved_at,  # per seed: transitions to the first >= 95 % greedy validation, or None
            "energy_used": _mean_std([e["mean_energy_used"] for e in own]),
            "train_wall_s": _mean_std([e["wall_time_s"] for e in evals]),
            "random": {k: b["random"][k] for k in ("success_rate", "mean_steps")},
            "planner": {k: b["planner"][k] for k in ("success_rate", "mean_steps")},
            # the proven optimum where it can be computed, else the proven lower bound (docs/optimum.md)
            "optimum": {"kind": "optimal" if "optimal" in b else "bound",
                        "mean_steps": b.get("optimal", b.get("bound", {})).get("mean_steps", float("nan"))}}


def results_markdown(doc: dict) -> str:
    lines = [f"# {doc['title']}", "",
             f"Greedy evaluation on {doc['eval_missions']} held-out missions, mean ± std over {doc['seeds']} seed(s), "
             f"{budget_text(doc)} of training per run (profile `fast`, but `wide` for the random task cells "
             "of the length-location study, plus the variant's change; each row's profile is in results.json). "
             "Random play and the planner fly the same missions; failed missions count the 600-step cap. "
             "Training-window success is the paper's own metric: the last window of training episodes, with exploration."
             + (f" Scenario changes for every variant: `{' '.join(doc['scenario_changes'])}`."
                if doc.get("scenario_changes") else ""), "",
             "Optimum steps: the proven optimum of the same missions, or (marked >=) a proven lower bound where the "
             "exact search is out of reach (docs/optimum.md).",
             "",
             f"Solved after: collected transitions at a run's first greedy validation (100 missions) with >= "
             f"{100 * SOLVED_SUCCESS:.0f} % success, mean over the seeds that got there.",
             ""]
    headers = ["variant", "reward", "learned success", "learned steps", "solved after", "training-window success",
               "random success", "random steps", "planner success", "planner steps", "optimum steps",
               "paper's claim"]
    rows = [[variant_text(r, doc), r["reward_mode"],
             f"{100 * r['success']['mean']:.1f} ± {100 * r['success']['std']:.1f} %",
             f"{r['steps']['mean']:.1f} ± {r['steps']['std']:.1f}", solved_text(r),
             _window_text(r["train_window_success"]), f"{100 * r['random']['success_rate']:.1f} %",
             f"{r['random']['mean_steps']:.1f}", f"{100 * r['planner']['success_rate']:.1f} %",
             f"{r['planner']['mean_steps']:.1f}", _optimum_text(r), r["claim"]] for r in doc["rows"]]
    lines.append(markdown_table(headers, rows, align="ll" + "r" * 9 + "l"))
    return "\n".join(lines) + "\n"


def variant_text(row: dict, doc: dict) -> str:
    """The variant's name, '(1 of 3 seeds)' when a study gathered with --finished-only holds fewer,
    and the budget its runs were trained with where it is not the study's (e.g. '30000 transitions')."""
    held = row.get("seeds", doc["seeds"])
    notes = [f"{held} of {doc['seeds']} seeds"] if held < doc["seeds"] else []
    study_budget = {"env_steps": doc.get("env_steps_per_run"), "time_s": doc.get("budget_s_per_run")}
    own = {budget_text({"env_steps_per_run": b.get("env_steps"), "budget_s_per_run": b.get("time_s")})
           for b in row.get("budgets") or [] if b and
           (b.get("env_steps"), b.get("time_s")) != (study_budget["env_steps"], study_budget["time_s"])}
    notes += sorted(own)
    return row["variant"] + (f" ({'; '.join(notes)})" if notes else "")


def solved_text(row: dict) -> str:
    """'20000 ± 5000', '25000 (2 of 3 seeds; 1 never)', 'never', or '-' (results from before the field)."""
    values = row.get("solved_at")
    if values is None:
        return "-"
    reached = [v for v in values if v is not None]
    if not reached:
        return "never"
    ms = _mean_std(reached)
    text = f"{ms['mean']:.0f}" + (f" ± {ms['std']:.0f}" if len(reached) > 1 else "")
    never = len(values) - len(reached)
    return text + (f" ({len(reached)} of {len(values)} seeds; {never} never)" if never else "")


def _window_text(ms: dict) -> str:
    """The training-window success, or '-' for a run too short to end a window of episodes."""
    if ms["mean"] != ms["mean"]:
        return "-"
    return f"{100 * ms['mean']:.1f} ± {100 * ms['std']:.1f} %"


def _optimum_text(row: dict) -> str:
    o = row.get("optimum")  # absent in results written before the optimum existed
    if o is None:
        return "-"
    return f"{'>= ' if o['kind'] == 'bound' else ''}{o['mean_steps']:.2f}"


def _plots(study: Study, out: Path) -> None:
    from .plots import plot_runs

    for group, names in study.groups:
        dirs = [out / "runs" / _safe(n) / "seed0" for n in names]
        dirs = [d for d in dirs if (d / "metrics.csv").is_file()]
        if dirs:
            plot_runs([str(d) for d in dirs], out / f"{study.name}-{_safe(group)}.png",
                      title=f"{study.title} (seed 0)", labels=[d.parent.name for d in dirs])
