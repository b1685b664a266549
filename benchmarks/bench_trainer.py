"""Trainer benchmarks (docs/benchmarks.md (Training)).

1. ``throughput``: training samples per second of one double-DQN gradient step for all K
   drones (K x batch samples), the stacked ensemble against a Python loop over K separate
   ``nn.Sequential`` policy/target pairs doing the same math (same shapes, same loss, one
   fused Adam over all parameters in both), K in {4, 26}. Both run side by side in one
   process, interleaved in rounds, and the medians over rounds are compared.
   A third column runs K independent agents (own Adam, own backward each). Each of them
   runs in fp32 and under bf16 autocast (``--precision``), as ``modn train --precision``.
2. ``speed``: transitions per CPU second of whole training steps (acting, env, replay,
   augmentation, gradient steps) of ``DQNTrainer`` in one or more source trees, side by side:
   ``--tree /tmp/h5-base`` (a ``git worktree`` of an older commit) against the current tree,
   the trees alternating in rounds, each round a fixed count of transitions after the replay
   has filled, so the number is counted work over CPU time (load-independent up to cache effects).
3. ``quality``: wall-clock time until a greedy evaluation on held-out missions reaches a
   target (``modn train --stop-success/--stop-steps``), per scenario, within a budget.

Usage:
    .venv/bin/python benchmarks/bench_trainer.py throughput [--rounds 7] [--steps 30]
    .venv/bin/python benchmarks/bench_trainer.py speed --tree /tmp/h5-base --tree . --scenario grid-8 --set reach_features=true
    .venv/bin/python benchmarks/bench_trainer.py quality --scenario paper-fixed --budget 120 --seeds 3
    .venv/bin/python benchmarks/bench_trainer.py quality --scenario paper-random --set reach_features=true --profile wide
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch
from torch import nn

from mission import obs_size, presets
from trainer.dqn import double_dqn_target, td_loss
from trainer.qnet import StackedQNet


def _loop_nets(K: int, obs: int, hidden: tuple[int, ...]) -> list[nn.Sequential]:
    nets = []
    for _ in range(K):
        sizes = (obs, *hidden, 10)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(nn.ReLU())
        nets.append(nn.Sequential(*layers))
    return nets


def _batch(K: int, B: int, obs: int):
    g = torch.Generator().manual_seed(0)
    return (torch.rand(K, B, obs, generator=g), torch.randint(0, 10, (K, B), generator=g),
            torch.randn(K, B, generator=g), torch.rand(K, B, obs, generator=g), (torch.rand(K, B, generator=g) < 0.05).float())


def _autocast(precision: str):
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")


def stacked_step_fn(K, obs, hidden, B, precision="fp32"):
    policy, target = StackedQNet(K, obs, hidden), StackedQNet(K, obs, hidden)
    target.requires_grad_(False)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3, fused=True)
    o, a, r, o2, d = _batch(K, B, obs)

    def step():
        with _autocast(precision):  # the trainer's learn() does exactly this
            y = double_dqn_target(policy, target, r, o2, d, 0.9)
            loss = td_loss(policy, o, a, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def loop_step_fn(K, obs, hidden, B, precision="fp32"):
    policies, targets = _loop_nets(K, obs, hidden), _loop_nets(K, obs, hidden)
    for t in targets:
        t.requires_grad_(False)
    opt = torch.optim.Adam([p for n in policies for p in n.parameters()], lr=1e-3, fused=True)
    o, a, r, o2, d = _batch(K, B, obs)

    def step():
        loss = 0.0
        with _autocast(precision):
            for k in range(K):
                with torch.no_grad():
                    best = policies[k](o2[k]).argmax(dim=1, keepdim=True)
                    y = r[k] + 0.9 * (1 - d[k]) * targets[k](o2[k]).gather(1, best).squeeze(1).float()
                q = policies[k](o[k]).gather(1, a[k][:, None]).squeeze(1).float()
                loss = loss + ((q - y) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def agents_step_fn(K, obs, hidden, B, precision="fp32"):
    """K independent DQN agents, as a per-agent implementation would run them: each with its
    own Adam and its own backward call (same math again, one more layer of Python)."""
    policies, targets = _loop_nets(K, obs, hidden), _loop_nets(K, obs, hidden)
    for t in targets:
        t.requires_grad_(False)
    opts = [torch.optim.Adam(n.parameters(), lr=1e-3, fused=True) for n in policies]
    o, a, r, o2, d = _batch(K, B, obs)

    def step():
        for k in range(K):
            with _autocast(precision):
                with torch.no_grad():
                    best = policies[k](o2[k]).argmax(dim=1, keepdim=True)
                    y = r[k] + 0.9 * (1 - d[k]) * targets[k](o2[k]).gather(1, best).squeeze(1).float()
                q = policies[k](o[k]).gather(1, a[k][:, None]).squeeze(1).float()
                loss = ((q - y) ** 2).mean()
            opts[k].zero_grad(set_to_none=True)
            loss.backward()
            opts[k].step()
    return step


def throughput(args) -> dict:
    torch.set_num_threads(args.threads)
    results = []
    for (K, preset), precision in ((c, p) for c in ((4, "paper-fixed"), (26, "grid-8")) for p in args.precision):
        obs = obs_size(presets.get(preset))
        fns = {"stacked": stacked_step_fn(K, obs, tuple(args.hidden), args.batch, precision),
               "loop": loop_step_fn(K, obs, tuple(args.hidden), args.batch, precision),
               "agents": agents_step_fn(K, obs, tuple(args.hidden), args.batch, precision)}
        for fn in fns.values():
            for _ in range(5):
                fn()  # warm-up
        rates = {name: [] for name in fns}
        for _ in range(args.rounds):  # interleaved, so both see the same machine load
            for name, fn in fns.items():
                t0 = time.perf_counter()
                for _ in range(args.steps):
                    fn()
                rates[name].append(args.steps * K * args.batch / (time.perf_counter() - t0))
        med = {name: statistics.median(v) for name, v in rates.items()}
        row = {"K": K, "obs": obs, "precision": precision, "hidden": list(args.hidden), "batch": args.batch,
               "stacked_samples_per_s": med["stacked"], "loop_samples_per_s": med["loop"],
               "agents_samples_per_s": med["agents"], "ratio": med["stacked"] / med["loop"],
               "ratio_vs_agents": med["stacked"] / med["agents"], "rounds": args.rounds, "steps_per_round": args.steps}
        results.append(row)
        print(f"K={K:2d} obs={obs:3d} {precision}: stacked {med['stacked']:10.0f} samples/s   loop {med['loop']:10.0f} samples/s   "
              f"agents {med['agents']:10.0f} samples/s   ratio {row['ratio']:.2f}x (vs agents {row['ratio_vs_agents']:.2f}x)",
              flush=True)
    return {"benchmark": "throughput", "threads": args.threads, "rows": results}


#: the child process of ``speed``: only APIs every tree since the stacked trainer has (DQNTrainer, PROFILES)
_SPEED_CHILD = r"""
import json, sys, time
from mission import presets
from trainer.dqn import DQNTrainer
from trainer.hyper import PROFILES
name, profile, count, sets = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
t = DQNTrainer(presets.apply_overrides(presets.get(name), sets), PROFILES[profile])
while t.replay.size <= t.hyper.learning_starts:
    t.step()
n0, u0, c0 = t.transitions, t.updates, time.process_time()
while t.transitions - n0 < count:
    t.step()
cpu = time.process_time() - c0
print(json.dumps({"transitions": t.transitions - n0, "updates": t.updates - u0, "cpu_s": cpu}))
"""


def speed(args) -> dict:
    import os
    import subprocess
    import sys

    runs: dict[str, list[dict]] = {tree: [] for tree in args.tree}
    for _ in range(args.rounds):
        for tree in args.tree:  # alternate, so every tree sees the same machine
            env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
            out = subprocess.run([sys.executable, "-c", _SPEED_CHILD, args.scenario, args.profile, str(args.count),
                                  json.dumps(args.set)], env=env, cwd=os.path.abspath(tree), check=True,
                                 capture_output=True, text=True, timeout=3600)
            runs[tree].append(json.loads(out.stdout.strip().splitlines()[-1]))
    rows = []
    for tree, rs in runs.items():
        rate = statistics.median(r["transitions"] / r["cpu_s"] for r in rs)
        upd = statistics.median(r["updates"] / r["cpu_s"] for r in rs)
        rows.append({"tree": tree, "transitions_per_cpu_s": rate, "updates_per_cpu_s": upd, "runs": rs})
        print(f"{tree}: {rate:8.0f} transitions / CPU s, {upd:7.0f} gradient steps / CPU s "
              f"(median of {len(rs)} rounds of {args.count} transitions)", flush=True)
    if len(rows) > 1:
        print(f"speed-up of {rows[-1]['tree']} over {rows[0]['tree']}: "
              f"{rows[-1]['transitions_per_cpu_s'] / rows[0]['transitions_per_cpu_s']:.2f}x", flush=True)
    return {"benchmark": "speed", "scenario": args.scenario, "set": args.set, "profile": args.profile, "rows": rows}


def quality(args) -> dict:
    from mission import presets as P
    from trainer.hyper import PROFILES
    import dataclasses
    from trainer.run import Budget, train

    s = P.apply_overrides(P.get(args.scenario), args.set)
    rows = []
    for seed in range(args.seed0, args.seed0 + args.seeds):
        h = dataclasses.replace(PROFILES[args.profile], seed=seed, stop_success=args.success, stop_steps=args.steps_target,
                                eval_every_s=args.eval_every, eval_missions=args.missions,
                                final_eval_missions=args.missions, **json.loads(args.hyper))
        with tempfile.TemporaryDirectory() as tmp:
            summary = train(tmp + "/run", s, h, Budget(time_s=args.budget), progress=False)
        ev, q = summary["eval"], summary["quality_reached"]
        # first validation at 100 % success within each step level (the planner's, +1, +12.5 %)
        firsts = {}
        for level in sorted({args.steps_target, ev["baselines"]["planner"]["mean_steps"] + 1}):
            hit = next((v for v in summary["validations"] if v["success_rate"] >= args.success
                        and v["mean_steps"] <= level), None)
            firsts[f"{level:g}"] = hit["wall_time_s"] if hit else None
        row = {"seed": seed, "reached": q is not None, "time_to_quality_s": q["wall_time_s"] if q else None,
               "first_time_at_steps": firsts,
               "best_validation": max(((v["success_rate"], -v["mean_steps"]) for v in summary["validations"]),
                                      default=None),
               "final_success": ev["success_rate"], "final_mean_steps": ev["mean_steps"], "wall_s": summary["wall_time_s"],
               "env_steps": summary["env_steps"], "planner_steps": ev["baselines"]["planner"]["mean_steps"],
               "random_success": ev["baselines"]["random"]["success_rate"],
               "random_steps": ev["baselines"]["random"]["mean_steps"]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return {"benchmark": "quality", "scenario": args.scenario, "set": args.set, "target_success": args.success,
            "target_steps": args.steps_target, "budget_s": args.budget, "profile": args.profile,
            "hyper": json.loads(args.hyper), "rows": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("throughput", help="stacked ensemble vs Python loop of K nn.Sequential")
    t.add_argument("--rounds", type=int, default=7, help="interleaved measurement rounds (median reported)")
    t.add_argument("--steps", type=int, default=30, help="gradient steps per round")
    t.add_argument("--batch", type=int, default=128, help="batch per drone")
    t.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="hidden widths")
    t.add_argument("--threads", type=int, default=1, help="torch threads")
    t.add_argument("--precision", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"],
                   help="arithmetic of the gradient steps (bf16 = autocast, as modn train --precision bf16)")
    t.add_argument("--json-out", default=None, help="also write the result to this JSON file")
    v = sub.add_parser("speed", help="transitions per CPU second of whole training steps, tree against tree")
    v.add_argument("--tree", action="append", required=True, help="source tree (repeat; the last is the new one)")
    v.add_argument("--scenario", default="paper-fixed", help="scenario preset")
    v.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="change one scenario field")
    v.add_argument("--profile", default="fast", help="hyperparameter profile (trainer.hyper.PROFILES)")
    v.add_argument("--count", type=int, default=4000, help="transitions per round after the replay has filled")
    v.add_argument("--rounds", type=int, default=3, help="rounds per tree (median reported)")
    v.add_argument("--json-out", default=None, help="also write the result to this JSON file")
    q = sub.add_parser("quality", help="wall-clock time to a greedy-evaluation target")
    q.add_argument("--scenario", default="paper-fixed", help="scenario preset")
    q.add_argument("--budget", type=float, default=120, help="seconds of training per seed")
    q.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="change one scenario field (repeatable), as modn train --set")
    q.add_argument("--seeds", type=int, default=3, help="seeds")
    q.add_argument("--success", type=float, default=1.0, help="target greedy success rate")
    q.add_argument("--steps-target", type=float, default=9.0, help="target greedy mean steps")
    q.add_argument("--eval-every", type=float, default=5.0, help="seconds between greedy evaluations")
    q.add_argument("--missions", type=int, default=200, help="held-out missions per evaluation")
    q.add_argument("--profile", default="fast", help="hyperparameter profile (trainer.hyper.PROFILES)")
    q.add_argument("--seed0", type=int, default=0, help="first seed")
    q.add_argument("--hyper", default="{}", help="JSON object of hyperparameter changes to the profile")
    q.add_argument("--json-out", default=None, help="also write the result to this JSON file")
    args = p.parse_args()
    from modn.alloc import tune_malloc
    tuned = tune_malloc()  # as `modn train` runs (modn/alloc.py): large temporaries stay mapped
    print(f"malloc tuned: {tuned}", flush=True)
    doc = {"throughput": throughput, "speed": speed, "quality": quality}[args.what](args)
    if getattr(args, "json_out", None):
        with open(args.json_out, "w") as f:
            json.dump(doc, f, indent=2)


if __name__ == "__main__":
    main()
