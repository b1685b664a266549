"""Every training hyperparameter, declared once with the one-line doc that becomes its --help.

Two profiles give the defaults:

* ``paper`` — the paper's loop and numbers (docs/trainer.md, "The algorithm"): one mission at a time, one update
  per step, target sync every 8000 updates, exploration 0.5 falling by 3e-6 per step to
  0.15. Faithful, and slow: tens of thousands of episodes.
* ``fast`` — the same algorithm tuned to reach the planner here in about a minute: many
  parallel missions, fewer updates per transition, a faster target sync and an
  exploration schedule that reaches a low floor within the first minute.

Any flag overrides the profile's value; ``config.json`` records the values actually used.
"""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from typing import Any

from mission.errors import InputError


AUGMENT = ("off", "tasks", "mirror", "both", "auto")
METHODS = ("dqn", "dagger")
EXPERTS = ("auto", "optimum", "rollout", "planner")
TIES = ("expert", "learner")
PRECISIONS = ("fp32", "bf16")


def _h(default: Any, doc: str, flag: str | None = None):
    return field(default=default, metadata={"doc": doc, "flag": flag})


@dataclass(frozen=True)
class Hyper:
    """One DQN per drone, trained as a stacked ensemble on E parallel missions."""

    seed: int = _h(0, "seed of network init, exploration, replay sampling and training missions")
    method: str = _h("dqn", "dqn (the paper's reinforcement learning) or dagger (imitate --expert on the states the "
                            "networks reach themselves; docs/trainer.md)")
    expert: str = _h("optimum", "dagger's teacher: optimum (the exact optimum re-solved from every state; small "
                                "scenarios), rollout (multiagent rollout over the planner: any scenario, never worse "
                                "than the planner, slower labels), planner (any scenario, at best the planner's steps) "
                                "or auto (the optimum where it can teach the scenario, else rollout up to 10 drones, "
                                "else the planner; the run prints and records the one it chose)")
    expert_decay: float = _h(20_000.0, "dagger: collected transitions over which the share of drone steps the expert "
                                       "flies falls linearly from 1 to 0 (the networks fly the rest)")
    ties: str = _h("expert", "dagger: which optimal joint action labels a state where several tie: expert (the expert's "
                             "fixed pick) or learner (the networks' own greedy joint action wherever the optimum "
                             "left fell by one after it; the expert's pick elsewhere; optimum expert only)")
    expert_workers: int = _h(0, "dagger: a second process for the expert beside the gradient steps: it runs the "
                                "optimum's solves, or labels half the missions for rollout (0 = all in the trainer's "
                                "own process; the labels, and so the run, are the same)")
    ema: float = _h(0.0, "dagger: the networks handed out (validated, exported) are a running average of the trained "
                         "ones, updated by this decay per gradient step (0 = off: the trained networks themselves)")
    greedy_envs: int = _h(0, "dagger: how many of the E missions are flown without exploration (the expert's share "
                             "still applies), so the states of the greedy networks' own rare loops get labelled")
    num_envs: int = _h(1, "E: parallel missions collected in one vectorised step")
    replay_ratio: float = _h(1.0, "gradient steps per collected transition (1 with E=1 is the paper's loop)")
    gamma: float = _h(0.9, "discount factor")
    lr: float = _h(1e-3, "Adam learning rate (the authors really trained at Adam's default 1e-3)")
    batch_size: int = _h(128, "transitions per drone per gradient step")
    buffer_size: int = _h(50_000, "replay capacity per drone, in transitions (a preallocated ring)")
    psi: int = _h(10, "learning starts once the replay holds more than batch_size * psi transitions")
    target_sync: int = _h(8000, "f: copy the policy nets into the target nets every f gradient steps")
    eps_start: float = _h(0.5, "exploration rate at the first step")
    eps_decay: float = _h(3e-6, "exploration decrease per collected transition")
    eps_floor: float = _h(0.15, "exploration cut-off (lowest rate)")
    augment: str = _h("off", "symmetries applied to sampled transitions: off, tasks (shuffle the unordered task slots), "
                             "mirror (half of them mirrored across the grid diagonal), both, or auto (both when task cells are random, else off)")
    precision: str = _h("fp32", "arithmetic of the gradient steps: fp32, or bf16 (autocast: matmuls in bfloat16; weights, "
                                "targets, loss and Adam in float32; acting, evaluation and export stay float32)")
    n_step: int = _h(1, "n of n-step returns: each stored transition sums n discounted rewards (fewer where the "
                        "mission ended) and bootstraps gamma^n later (1 = the paper's one-step target)")
    mask_explore: bool = _h(False, "exploration draws only useful actions: moves that stay inside the grid, hover, and "
                                   "execute only on an unfinished task (greedy actions, targets and evaluation are unmasked)")
    lr_half_life: float = _h(0.0, "collected transitions over which the learning rate halves (exponential decay; 0 = constant)")
    hidden: tuple[int, ...] = _h((50, 50), "hidden layer widths of every drone's network, comma-separated")
    threads: int = _h(1, "torch CPU threads (the networks are tiny, hence 1 by default)")
    window: int = _h(50, "training episodes per row of metrics.csv")
    eval_missions: int = _h(100, "held-out missions of every periodic greedy evaluation")
    final_eval_missions: int = _h(500, "held-out missions of the final greedy evaluation (eval.json)")
    eval_every_s: float = _h(10.0, "seconds of training between periodic greedy evaluations")
    eval_every_steps: int | None = _h(None, "collected transitions between periodic greedy evaluations; replaces eval-every-s, "
                                            "so a run with a --steps budget is bit-deterministic (docs/reproduction.md)")
    checkpoint_every_s: float = _h(60.0, "seconds of training between checkpoints")
    keep_best: bool = _h(True, "hand out (checkpoint, export, eval.json) the snapshot that did best on the validation missions")
    stop_success: float | None = _h(None, "stop early once a greedy validation evaluation reaches this success rate (with --stop-steps)")
    stop_steps: float | None = _h(None, "stop early once a greedy validation evaluation's mean steps are at most this (with --stop-success)")

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        self.validate()

    def validate(self) -> None:
        def fail(name: str, why: str) -> None:
            raise InputError(f"hyperparameter {name.replace('_', '-')}: {why} (got {getattr(self, name)!r})")

        for name in ("num_envs", "batch_size", "buffer_size", "psi", "target_sync", "threads", "window", "eval_missions",
                     "final_eval_missions"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                fail(name, "must be an integer >= 1")
        if not 0 < self.replay_ratio <= 64:
            fail("replay_ratio", "must be in (0, 64]")
        if not 0 <= self.gamma < 1:
            fail("gamma", "must be in [0, 1)")
        if not 0 < self.lr < 1:
            fail("lr", "must be in (0, 1)")
        for name in ("eps_start", "eps_floor"):
            if not 0 <= getattr(self, name) <= 1:
                fail(name, "must be in [0, 1]")
        if self.eps_floor > self.eps_start:
            fail("eps_floor", f"must be <= eps-start ({self.eps_start})")
        if isinstance(self.n_step, bool) or not isinstance(self.n_step, int) or not 1 <= self.n_step <= 32:
            fail("n_step", "must be an integer in [1, 32]")
        if not isinstance(self.mask_explore, bool):
            fail("mask_explore", "must be true or false")
        if not self.lr_half_life >= 0:
            fail("lr_half_life", "must be >= 0 (0 = constant)")
        if self.method not in METHODS:
            fail("method", f"must be one of {', '.join(METHODS)}")
        if self.expert not in EXPERTS:
            fail("expert", f"must be one of {', '.join(EXPERTS)}")
        if isinstance(self.expert_workers, bool) or self.expert_workers not in (0, 1):
            fail("expert_workers", "must be 0 or 1")
        if isinstance(self.greedy_envs, bool) or not isinstance(self.greedy_envs, int) or not 0 <= self.greedy_envs <= self.num_envs:
            fail("greedy_envs", f"must be an integer in [0, num-envs = {self.num_envs}]")
        if not 0 <= self.ema < 1:
            fail("ema", "must be in [0, 1)")
        if self.ties not in TIES:
            fail("ties", f"must be one of {', '.join(TIES)}")
        if not self.expert_decay >= 0:
            fail("expert_decay", "must be >= 0")
        if self.augment not in AUGMENT:
            fail("augment", f"must be one of {', '.join(AUGMENT)}")
        if self.precision not in PRECISIONS:
            fail("precision", f"must be one of {', '.join(PRECISIONS)}")
        if self.eps_decay < 0:
            fail("eps_decay", "must be >= 0")
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden):
            fail("hidden", "must be one or more positive layer widths, e.g. 64,64")
        if self.buffer_size < self.batch_size * self.psi:
            fail("buffer_size", f"must hold at least batch-size * psi = {self.batch_size * self.psi} transitions")
        if self.eval_every_steps is not None and (isinstance(self.eval_every_steps, bool) or self.eval_every_steps < 1):
            fail("eval_every_steps", "must be an integer >= 1")
        for name in ("eval_every_s", "checkpoint_every_s"):
            if not getattr(self, name) > 0:
                fail(name, "must be > 0")
        if (self.stop_success is None) != (self.stop_steps is None):
            fail("stop_success", "give --stop-success and --stop-steps together")
        if self.stop_success is not None and not 0 <= self.stop_success <= 1:
            fail("stop_success", "must be in [0, 1]")

    def epsilon(self, transitions: int) -> float:
        """The exploration rate after ``transitions`` collected transitions (linear decay, floor)."""
        return max(self.eps_floor, self.eps_start - self.eps_decay * transitions)

    @property
    def learning_starts(self) -> int:
        return self.batch_size * self.psi

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Hyper":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise InputError(f"unknown hyperparameter(s): {', '.join(sorted(unknown))}")
        return cls(**data)


#: fields that only steer evaluation and bookkeeping: a resumed run may change them.
RUN_CONTROL = ("keep_best", "eval_missions", "final_eval_missions", "eval_every_s", "eval_every_steps", "checkpoint_every_s", "stop_success", "stop_steps")


PROFILES: dict[str, Hyper] = {
    "paper": Hyper(),
    "fast": Hyper(num_envs=16, replay_ratio=0.25, target_sync=500, eps_start=1.0, eps_decay=2e-5, eps_floor=0.05,
                  hidden=(64, 64), psi=4, augment="auto"),
}
# random task cells: wider nets, bigger batches, slower exploration decay and target sync
PROFILES["wide"] = dataclasses.replace(PROFILES["fast"], hidden=(128, 128), batch_size=256, eps_decay=1e-5,
                                       target_sync=1000)


# learning from the optimum (DAgger; docs/trainer.md, "Learning from the optimum"): the default of modn train
# (replay ratio 0.25: labels, not gradient steps, are what it lacks; 1.0 reached 98 % in 120 s where
# 0.25 reached 100 % at 8.07 steps; lr halves every 150 000 transitions for the last fraction of a step;
# 1000 validation missions: a snapshot whose greedy networks loop on one mission in a few thousand is not
# handed out, and the pick among snapshots ~0.1 step apart is not left to the noise of 200 missions)
PROFILES["imitate"] = dataclasses.replace(PROFILES["fast"], method="dagger", expert="auto", replay_ratio=0.25,
                                          hidden=(128, 128), eps_start=0.05, eps_decay=0.0, eps_floor=0.05,
                                          buffer_size=200_000, augment="off", lr_half_life=150_000.0,
                                          eval_missions=1000, ties="learner", ema=0.999, greedy_envs=4,
                                          expert_workers=1)
#: the profile of modn train when --profile is not given
DEFAULT_PROFILE = "imitate"
#: imitate's widths when the task cells are fixed: 64-wide layers fly paper-fixed's optimum as soon as 128-wide ones
#: (first validation, ~10 s, 3 seeds each; docs/trainer.md, "Width") with a quarter of the multiply-adds, which is
#: what the flight controller pays for every decision (docs/embedded.md)
FIXED_TASKS_HIDDEN = (64, 64)


def profile_for(name: str, scenario) -> Hyper:
    """The defaults of profile ``name`` for ``scenario``: the profile itself, with imitate's layers narrowed to
    FIXED_TASKS_HIDDEN where the task cells are fixed (random cells need the finer position features of 128)."""
    base = PROFILES[name]
    if name == "imitate" and scenario is not None and scenario.task_cells is not None:
        base = dataclasses.replace(base, hidden=FIXED_TASKS_HIDDEN)
    return base


# ---------------------------------------------------------------------- argparse
def _parse_hidden(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(w) for w in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 64,64, got {text!r}") from None
    return widths


def _optional_float(text: str) -> float:
    return float(text)


def _parse_bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def add_hyper_args(p: argparse.ArgumentParser) -> None:
    """One flag per field; the default is None so we can tell which ones the user set."""
    g = p.add_argument_group(f"hyperparameters (defaults: --profile {DEFAULT_PROFILE}; paper values in brackets)")
    g.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="the defaults of every hyperparameter below: 'imitate' (DAgger against the strongest expert that fits "
                        "the scenario, --expert auto), 'fast' (DQN tuned here), 'wide' (fast with wider nets for "
                        f"random task cells) or 'paper' (the paper's numbers, docs/trainer.md) (default: {DEFAULT_PROFILE})")
    fast, paper = PROFILES[DEFAULT_PROFILE], PROFILES["paper"]
    for f in dataclasses.fields(Hyper):
        flag = "--" + f.name.replace("_", "-")
        kind = {"int": int, "int | None": int, "float": float, "bool": _parse_bool, "str": str, "tuple[int, ...]": _parse_hidden}.get(str(f.type), _optional_float)
        show = lambda v: ",".join(map(str, v)) if isinstance(v, tuple) else v  # noqa: E731
        metavar = {"int": "N", "int | None": "N", "bool": "BOOL", "str": "MODE", "tuple[int, ...]": "W,W"}.get(str(f.type), "X")
        default = show(getattr(fast, f.name))
        if f.name == "hidden" and DEFAULT_PROFILE == "imitate":
            default += f"; {show(FIXED_TASKS_HIDDEN)} where the task cells are fixed"
        g.add_argument(flag, dest=f.name, type=kind, default=None, metavar=metavar,
                       help=f"{f.metadata['doc']} (default: {default} [{show(getattr(paper, f.name))}])")


def given_hyper(args: argparse.Namespace) -> dict[str, Any]:
    """The hyperparameters set on the command line (not the profile's defaults)."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(Hyper) if getattr(args, f.name, None) is not None}


def hyper_from_args(args: argparse.Namespace, scenario=None) -> Hyper:
    """The profile's defaults for ``scenario`` (:func:`profile_for`), then every flag the user set."""
    return dataclasses.replace(profile_for(args.profile or DEFAULT_PROFILE, scenario), **given_hyper(args))
