"""A training run on disk: budgets, progress bar, metrics, periodic evaluation, checkpoints,
resume, and a clean stop on Ctrl-C / SIGTERM (checkpoint first).

RUN_DIR/
    config.json              scenario, hyperparameters, versions
    metrics.csv              one row per window of training episodes
    checkpoints/latest.pt    policy + full training state (resume, export)
    eval.json                final greedy evaluation beside random and planner
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mission import Scenario
from mission.errors import InputError

from .checkpoint import LATEST, load_checkpoint, save_checkpoint
from .dqn import DQNTrainer
from .evaluate import evaluate, evaluate_greedy
from .hyper import RUN_CONTROL, Hyper
from .metrics import EpisodeWindow, MetricsFile


@dataclass(frozen=True)
class Budget:
    """When to stop, counted over the whole run (a resumed run continues to the same totals)."""

    time_s: float | None = None
    episodes: int | None = None
    env_steps: int | None = None

    def __post_init__(self) -> None:
        if self.time_s is None and self.episodes is None and self.env_steps is None:
            raise InputError("give a budget: --time-budget SECONDS, --episodes N or --steps N")
        if self.time_s is not None and not self.time_s > 0:
            raise InputError(f"--time-budget must be > 0 seconds, got {self.time_s}")
        for name, v in (("--episodes", self.episodes), ("--steps", self.env_steps)):
            if v is not None and v < 1:
                raise InputError(f"{name} must be >= 1, got {v}")

    def reached(self, wall: float, episodes: int, env_steps: int) -> bool:
        return ((self.time_s is not None and wall >= self.time_s)
                or (self.episodes is not None and episodes >= self.episodes)
                or (self.env_steps is not None and env_steps >= self.env_steps))


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        modn = version("modn")
    except PackageNotFoundError:
        modn = "unknown"
    return {"modn": modn, "python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}


def write_json(path: Path, doc: dict) -> None:
    from .durable import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=2, sort_keys=True) + "\n")


class _StopSignals:
    """Turn SIGINT / SIGTERM into a flag the loop checks, so it can checkpoint before leaving."""

    def __init__(self) -> None:
        self.received: str | None = None
        self._old: dict = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def _handle(self, signum, frame) -> None:
        self.received = signal.Signals(signum).name

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _check_resume_hyper(saved: Hyper, given: dict) -> Hyper:
    changed = {k: v for k, v in given.items() if getattr(saved, k) != (tuple(v) if isinstance(v, list) else v)}
    locked = sorted(k for k in changed if k not in RUN_CONTROL)
    if locked:
        raise InputError("a resumed run keeps its training hyperparameters; drop "
                         + ", ".join(f"--{k.replace('_', '-')}" for k in locked)
                         + " (or start a new run with --out)")
    return dataclasses.replace(saved, **changed)


def check_method(scenario: Scenario, hyper: Hyper) -> Hyper:
    """``hyper`` with ``--expert auto`` replaced by the expert it chooses for ``scenario`` (so config.json and a
    resumed run name the teacher actually used); InputError (naming the alternative) where the expert cannot
    handle ``scenario``."""
    if hyper.method != "dagger":
        return hyper
    if hyper.expert == "auto":
        from .imitate import choose_expert

        return dataclasses.replace(hyper, expert=choose_expert(scenario)[0])
    if hyper.expert == "optimum":
        from mission.expert import check_expert

        check_expert(scenario)
    return hyper


def describe_expert(scenario: Scenario, hyper: Hyper) -> str | None:
    """One line saying which expert ``--expert auto`` chose for ``scenario`` and why (None for any other method)."""
    if hyper.method != "dagger" or hyper.expert != "auto":
        return None
    from .imitate import choose_expert

    name, why = choose_expert(scenario)
    return f"expert: {name} (--expert auto: {why}; --expert names another)"


def make_trainer(scenario: Scenario, hyper: Hyper):
    """The learner of ``hyper.method``: DQN, or DAgger against ``hyper.expert`` (trainer/imitate.py)."""
    if hyper.method == "dagger":
        from .imitate import ImitationTrainer

        return ImitationTrainer(scenario, hyper)
    return DQNTrainer(scenario, hyper)


def _open_run(run_dir: Path, scenario: Scenario | None, hyper: Hyper | None, budget: Budget, resume: bool,
              given_hyper: dict | None):
    """(scenario, hyper, checkpoint or None): a resumed run's own, or a new run's config.json written."""
    if resume:
        ckpt = load_checkpoint(run_dir, scenario=scenario, with_train_state=True)
        if ckpt.train_state is None:
            raise InputError(f"{ckpt.path} holds no training state; it cannot be resumed")
        saved, given = Hyper.from_dict(ckpt.hyper), dict(given_hyper or {})
        if given.get("expert") == "auto" and saved.method == "dagger":  # auto names the expert it chose then
            from .imitate import choose_expert

            given["expert"] = choose_expert(ckpt.scenario)[0]
        return ckpt.scenario, _check_resume_hyper(saved, given), ckpt
    if scenario is None or hyper is None:
        raise ValueError("a new run needs a scenario and hyperparameters")
    if (run_dir / "checkpoints" / LATEST).exists():
        raise InputError(f"{run_dir} already holds a training run; use --resume to continue it or choose another --out")
    hyper = check_method(scenario, hyper)  # an expert that cannot teach this scenario refuses before anything is written
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "config.json", {"scenario": scenario.to_dict(), "hyper": hyper.to_dict(),
                                         "budget": dataclasses.asdict(budget),
                                         "versions": versions(), "command": sys.argv[1:]})
    return scenario, hyper, None


class _Session:
    """One training session of a run: the trainer and its bookkeeping (metrics, validations, the best
    snapshot, checkpoints), restored from a checkpoint when the run is resumed."""

    def __init__(self, run_dir: Path, scenario: Scenario, hyper: Hyper, ckpt, tensorboard: bool):
        from .tensorboard_log import open_log

        self.run_dir, self.scenario, self.hyper = run_dir, scenario, hyper
        self.trainer = make_trainer(scenario, hyper)
        self.window, self.best = EpisodeWindow(), BestSnapshot(hyper.keep_best)
        self.wall_before, self.last_eval = 0.0, None
        if ckpt is not None:
            st = ckpt.train_state
            self.trainer.load_state(st["policy"], st)
            self.window.load_state(st["window"])
            self.best.load_state(st["best"])
            self.wall_before, self.last_eval = float(ckpt.provenance["wall_time_s"]), st["last_eval"]
            self.metrics = MetricsFile(run_dir / "metrics.csv", keep_rows=int(st["metrics_rows"]))
        else:
            self.metrics = MetricsFile(run_dir / "metrics.csv")
        self.board = open_log(run_dir, tensorboard)
        self.validations: list[dict] = []  # this session's validation results (for time-to-quality)
        self.pending_greedy = None
        self.start = time.monotonic()

    def wall(self) -> float:
        return self.wall_before + time.monotonic() - self.start

    def provenance(self, wall: float, test_eval: dict | None) -> dict:
        tr = self.trainer
        return {"run_dir": str(self.run_dir.resolve()), "seed": self.hyper.seed, "env_steps": tr.transitions,
                "episodes": tr.episodes, "updates": tr.updates, "wall_time_s": round(wall, 3),
                "eval": test_eval, "selected": self.best.describe(tr)}

    def checkpoint(self, wall: float, test_eval: dict | None = None, metrics_rows: int | None = None) -> None:
        tr = self.trainer
        st = tr.state()
        st["policy"] = {k: v.detach().clone() for k, v in tr.policy.state_dict().items()}
        st["window"], st["best"], st["last_eval"] = self.window.state(), self.best.state(), self.last_eval
        # rows the resumed run keeps: a final partial-window row is dropped and rewritten whole
        st["metrics_rows"] = self.metrics.rows if metrics_rows is None else metrics_rows
        save_checkpoint(self.run_dir / "checkpoints" / LATEST, self.scenario, self.best.selected(tr),
                        self.hyper.to_dict(), self.provenance(wall, test_eval), st)

    def validate(self) -> dict:
        # the networks alone (no loop guard): a snapshot that loops is judged by its loops
        ev = {**evaluate_greedy(self.scenario, self.trainer.policy, self.hyper.eval_missions, split="valid", guard=False),
              "wall_time_s": round(self.wall(), 3), "env_steps": self.trainer.transitions}
        self.best.offer(self.trainer, ev)
        self.validations.append(ev)
        self.board.validation(ev)
        return ev

    def record(self, info: dict, updated: bool, bar) -> None:
        """One collected step into the episode window; a full window becomes a metrics row."""
        tr, h = self.trainer, self.hyper
        self.window.add(info, self.scenario.max_steps, self.scenario.battery)
        if updated:
            self.window.add_loss(tr.last_loss)
        if len(self.window) < h.window:
            return
        row = self.window.row(tr.episodes, tr.transitions, tr.updates, tr.epsilon, self.wall(), self.pending_greedy)
        self.metrics.append(row)
        self.board.row(row)
        self.pending_greedy, self.window = None, EpisodeWindow()
        if bar is not None:
            bar.set_postfix(success=f"{row['success_rate']:.2f}", steps=f"{row['mean_steps']:.1f}",
                            eps=f"{tr.epsilon:.3f}", greedy=_greedy_text(self.last_eval), refresh=False)

    def loop(self, budget: Budget, progress: bool) -> tuple[str, dict | None]:
        """Train until the budget, a quality stop or a signal: (stop reason, quality-reaching validation)."""
        tr, h = self.trainer, self.hyper
        # by collected transitions when eval_every_steps is set (at its multiples, so a resumed run keeps
        # the schedule of an unbroken one): the validations, and so the handed-out snapshot, then do not
        # depend on the machine's speed (docs/reproduction.md, "Determinism")
        by_steps = h.eval_every_steps is not None
        every = h.eval_every_steps if by_steps else h.eval_every_s
        clock = (lambda: tr.transitions) if by_steps else self.wall
        after = (lambda: (tr.transitions // every + 1) * every) if by_steps else (lambda: self.wall() + every)
        next_eval, next_ckpt = after(), self.wall() + h.checkpoint_every_s
        stop, quality_at = None, None
        bar = _progress_bar(progress, budget, tr, self.wall())
        with _StopSignals() as signals:
            while stop is None:
                if signals.received or budget.reached(self.wall(), tr.episodes, tr.transitions):
                    stop = signals.received or "budget"
                    break
                updates_before = tr.updates
                info = tr.step()
                self.record(info, tr.updates > updates_before, bar)
                if clock() >= next_eval:
                    self.last_eval = self.pending_greedy = self.validate()
                    next_eval = after()
                    if _quality_reached(h, self.last_eval):
                        stop, quality_at = "quality", self.last_eval
                if stop is None and self.wall() >= next_ckpt:
                    self.checkpoint(self.wall())
                    next_ckpt = self.wall() + h.checkpoint_every_s
                if bar is not None:
                    _advance(bar, budget, tr, self.wall())
        if bar is not None:
            bar.close()
        self.board.close()
        return stop, quality_at

    def finish(self, stop: str, quality_at: dict | None) -> dict:
        """Checkpoint, final validation and the test evaluation (eval.json); returns that document."""
        tr, h = self.trainer, self.hyper
        self.checkpoint(self.wall())  # before the final evaluation, so an interrupt there loses nothing
        if h.keep_best and quality_at is None:
            self.validate()  # the final policy competes with the best snapshot too
        total_wall = self.wall()
        complete_rows = self.metrics.rows
        if len(self.window):  # the last, partial window (the checkpoint keeps it open for a resume)
            self.metrics.append(self.window.row(tr.episodes, tr.transitions, tr.updates, tr.epsilon, total_wall,
                                                self.pending_greedy))
        doc = evaluate(self.scenario, self.best.selected(tr), h.final_eval_missions)
        doc.update({"env_steps": tr.transitions, "episodes": tr.episodes, "updates": tr.updates,
                    "wall_time_s": round(total_wall, 3), "seed": h.seed, "reward_mode": self.scenario.reward_mode,
                    "method": h.method, "stop": stop, "quality_reached": quality_at,
                    "selected": self.best.describe(tr)})
        write_json(self.run_dir / "eval.json", doc)
        self.checkpoint(total_wall, {k: v for k, v in doc.items() if k != "baselines"}, metrics_rows=complete_rows)
        return doc


def train(run_dir: str | os.PathLike, scenario: Scenario | None, hyper: Hyper | None, budget: Budget,
          resume: bool = False, given_hyper: dict | None = None, progress: bool = True, tensorboard: bool = False) -> dict:
    """Train (or resume) a run; returns a summary dict. See the module doc for the layout.
    ``tensorboard`` also logs every metrics row and validation to RUN_DIR/tensorboard (docs/reproduction.md, "TensorBoard")."""
    run_dir = Path(run_dir)
    scenario, hyper, ckpt = _open_run(run_dir, scenario, hyper, budget, resume, given_hyper)
    session = _Session(run_dir, scenario, hyper, ckpt, tensorboard)
    stop, quality_at = session.loop(budget, progress)
    tr = session.trainer
    summary = {"run_dir": str(run_dir), "stop": stop, "env_steps": tr.transitions, "episodes": tr.episodes,
               "updates": tr.updates, "wall_time_s": round(session.wall(), 3), "quality_reached": quality_at,
               "validations": session.validations}
    if stop in ("SIGINT", "SIGTERM"):
        session.checkpoint(session.wall())
        summary["eval"] = None
        return summary
    summary["eval"] = session.finish(stop, quality_at)
    return summary


class BestSnapshot:
    """The policy to hand out: the best greedy result on the validation missions so far
    (most successes, then fewest steps; later wins ties), or simply the current policy."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.score: tuple[float, float] | None = None
        self.weights: dict | None = None
        self.eval: dict | None = None
        self._net = None

    def offer(self, trainer: DQNTrainer, ev: dict) -> None:
        score = (ev["success_rate"], -ev["mean_steps"])
        if self.enabled and (self.score is None or score >= self.score):
            self.score, self.eval = score, ev
            self.weights = {k: v.detach().clone() for k, v in trainer.policy.state_dict().items()}

    def selected(self, trainer: DQNTrainer):
        if not self.enabled or self.weights is None:
            return trainer.policy
        if self._net is None:
            from .qnet import StackedQNet

            p = trainer.policy
            self._net = StackedQNet(p.n_drones, p.obs_size, p.hidden, p.n_actions)
        self._net.load_state_dict(self.weights)
        return self._net

    def describe(self, trainer: DQNTrainer) -> dict:
        if not self.enabled or self.weights is None:
            return {"policy": "final", "env_steps": trainer.transitions}
        return {"policy": "best-validation", "env_steps": self.eval["env_steps"], "wall_time_s": self.eval["wall_time_s"],
                "validation": {k: self.eval[k] for k in ("success_rate", "mean_steps", "missions")}}

    def state(self) -> dict:
        return {"score": list(self.score) if self.score else None, "weights": self.weights, "eval": self.eval}

    def load_state(self, st: dict) -> None:
        self.score = tuple(st["score"]) if st["score"] else None
        self.weights, self.eval = st["weights"], st["eval"]


def _quality_reached(h: Hyper, ev: dict) -> bool:
    return h.stop_success is not None and ev["success_rate"] >= h.stop_success and ev["mean_steps"] <= h.stop_steps


def _greedy_text(ev: dict | None) -> str:
    return "-" if ev is None else f"{100 * ev['success_rate']:.0f}%/{ev['mean_steps']:.1f}"


def _progress_bar(enabled: bool, budget: Budget, trainer: DQNTrainer, wall: float):
    if not enabled:
        return None
    from tqdm import tqdm

    if budget.episodes is not None:
        total, unit, n = budget.episodes, "ep", trainer.episodes
    elif budget.env_steps is not None:
        total, unit, n = budget.env_steps, "step", trainer.transitions
    else:
        total, unit, n = budget.time_s, "s", wall
    return tqdm(total=total, initial=n, unit=unit, dynamic_ncols=True, file=sys.stderr, mininterval=1.0,
                bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} {unit} [{elapsed}<{remaining}{postfix}]")


def _advance(bar, budget: Budget, trainer: DQNTrainer, wall: float) -> None:
    if budget.episodes is not None:
        n = trainer.episodes
    elif budget.env_steps is not None:
        n = trainer.transitions
    else:
        n = wall
    if n - bar.n >= (bar.total or 1) / 200 or n >= (bar.total or 0):
        bar.update(min(n, bar.total) - bar.n)
