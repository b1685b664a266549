"""Greedy evaluation on fixed held-out missions, beside random play, the planner, multiagent rollout
over the planner and the optimum (or its proven lower bound).

The held-out missions come from :data:`EVAL_SEED`, a seed sequence no integer training
seed can equal, so a policy is never judged on missions it trained on (for scenarios
with random cells or lengths). Random play, the planner and the optimum fly the very same missions.
"""
from __future__ import annotations

import numpy as np
import torch

from mission import MissionEnv, Scenario, sample_missions
from mission import optimum
from mission.baselines import Policy, random_policy, planner_policy, run_missions, summarize
from mission.loopguard import GuardedPolicy
from mission.rollout import rollout_policy
from mission.errors import InputError

from .qnet import StackedQNet

#: seed sequence of the held-out test missions ("modn" + "eval"): distinct from every int seed.
EVAL_SEED = (0x6D6F646E, 0x6576616C)
#: seed sequence of the validation missions, used during training to pick the best snapshot
#: and to stop early, so the test missions of eval.json never steer training.
VALID_SEED = (0x6D6F646E, 0x76616C69)


def greedy_policy(qnet: StackedQNet) -> Policy:
    """``fn(env) -> actions (E, K)``: every drone takes the argmax of its own Q-values; no exploration."""
    def act(env: MissionEnv) -> np.ndarray:
        with torch.inference_mode():
            q = qnet(torch.from_numpy(env.observe()))  # (K, E, n_actions)
        return q.argmax(dim=2).T.numpy()
    return act


def eval_missions(s: Scenario, n: int, split: str = "test"):
    """The fixed held-out missions of a scenario: ``test`` (eval.json) or ``valid`` (during training)."""
    if n < 1:
        raise InputError(f"missions must be >= 1, got {n}")
    seeds = {"test": EVAL_SEED, "valid": VALID_SEED}
    if split not in seeds:
        raise InputError(f"unknown mission split {split!r}; choose test or valid")
    return sample_missions(s, n, np.random.default_rng(seeds[split]))


def report_dict(report) -> dict:
    d = report.to_dict()
    return {k: d[k] for k in ("policy", "missions", "success_rate", "mean_steps", "median_steps", "mean_energy_used")}


def baseline_reports(s: Scenario, n: int) -> dict[str, dict]:
    """Random play, the planner, rollout over the planner, the proven lower bound and, where it can be computed, the
    exact optimum (docs/optimum.md), all on the held-out missions."""
    m = eval_missions(s, n)
    rng = np.random.default_rng([EVAL_SEED[0], EVAL_SEED[1], 1])
    out = {
        "random": report_dict(summarize(s, "random", run_missions(s, m, random_policy(rng)))),
        "planner": report_dict(summarize(s, "planner", run_missions(s, m, planner_policy))),
        "rollout": report_dict(summarize(s, "rollout", run_missions(s, m, rollout_policy(planner_policy)))),
        "bound": report_dict(summarize(s, "bound", optimum.bound_result(s, m))),
    }
    try:
        out["optimal"] = report_dict(summarize(s, "optimal", optimum.optimal_rollout(s, m)))
    except InputError:
        pass  # too large a search, or the battery binds: the bound stands alone
    return out


def evaluate_greedy(s: Scenario, qnet: StackedQNet, n: int, split: str = "test", guard: bool = True) -> dict:
    """success_rate, mean_steps (failed = step cap), median_steps, mean_energy_used, missions, and
    ``handovers``: the missions the loop guard handed to the planner (mission.loopguard; the
    companion applies the same rule, so this is what a fleet flies). ``guard=False``: the networks
    alone, every mission to its end."""
    was_training = qnet.training
    qnet.eval()
    policy = GuardedPolicy(greedy_policy(qnet), s) if guard else greedy_policy(qnet)
    try:
        result = run_missions(s, eval_missions(s, n, split), policy, per_mission=True)
    finally:
        qnet.train(was_training)
    return {**report_dict(summarize(s, "greedy", result)), "handovers": policy.handovers if guard else None}


def networks_alone(ev: dict) -> dict:
    """The networks' own greedy result in an eval.json document (without the loop guard's
    handovers); a document from before the guard is that already."""
    return ev.get("networks_alone") or ev


def evaluate(s: Scenario, qnet: StackedQNet, n: int = 200, baselines: dict | None = None) -> dict:
    """The eval.json document: the greedy result as a fleet flies it (with the loop guard) at top
    level, the networks alone on the same missions beside it, then the baselines."""
    doc = evaluate_greedy(s, qnet, n)
    # with no handover the guard changed no action, so the networks alone flew exactly these missions
    alone = evaluate_greedy(s, qnet, n, guard=False) if doc["handovers"] else doc
    doc["networks_alone"] = {k: v for k, v in alone.items() if k != "handovers"}
    doc["baselines"] = baselines if baselines is not None else baseline_reports(s, n)
    doc["eval_seed"] = list(EVAL_SEED)
    doc["scenario"] = s.name
    return doc
