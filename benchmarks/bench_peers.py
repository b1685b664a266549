"""modn's trainer beside the MARL ecosystem's standard recipe (docs/peers.md, docs/benchmarks.md (Peers)).

``train``: modn's DQN trainer, SB3 DQN and SB3 PPO (one network shared by all drones,
through PettingZoo + SuperSuit: ``agent_indicator_v0`` -> ``pettingzoo_env_to_vec_env_v1``
-> ``concat_vec_envs_v1(..., base_class="stable_baselines3")``) get the same scenario and
the same wall-clock budget each. All three follow modn's protocol: a greedy evaluation on
the validation missions every ``--eval-every`` seconds inside the budget keeps the best
snapshot; after the budget that snapshot flies the 500 held-out test missions
(trainer/evaluate.py) beside random play and the planner on the very same missions.
One JSON line per (trainer, seed) cell goes to ``--out``; cells already there are skipped,
so an interrupted table resumes. ``table`` turns that file into the markdown table.

``adapter``: mission steps per second of the PettingZoo adapter alone and through the
recipe's wrappers, interleaved in rounds (medians).

Usage:
    nice -n 10 .venv/bin/python benchmarks/bench_peers.py train --scenario paper-fixed --budget 120 --seeds 3 \\
        --out runs/peers.jsonl
    nice -n 10 .venv/bin/python benchmarks/bench_peers.py train --scenario paper-random --set reach_features=true \\
        --profile wide --budget 600 --seeds 1 --out runs/peers.jsonl
    .venv/bin/python benchmarks/bench_peers.py table runs/peers.jsonl
    .venv/bin/python benchmarks/bench_peers.py adapter --scenario paper-fixed [--adapter pz_before]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from mission import MissionEnv, Scenario, presets
from mission.baselines import run_missions, summarize
from mission.tables import markdown_header, markdown_row
from adapters.pettingzoo_env import MissionParallelEnv
from trainer.evaluate import baseline_reports, eval_missions, report_dict

#: the SB3 settings (hand-picked once for these small worlds, not tuned per scenario; docs/peers.md).
#: DQN replays as much as modn's fast profile: one gradient step of 512 samples per VecEnv step
#: (4 missions x 4 drones = 16 transitions) = 32 samples per transition, as 0.25 steps x 4 x 128 per mission step;
#: its target net syncs every 500 gradient steps (SB3 counts 8000 transitions), learning starts as modn's (psi 4 x 128).
SB3_DQN = dict(learning_rate=1e-3, buffer_size=100_000, learning_starts=2_048, batch_size=512, train_freq=1,
               gradient_steps=1, target_update_interval=8_000, gamma=0.9, exploration_initial_eps=1.0,
               exploration_final_eps=0.05)
#: exploration decays over this many agent transitions (modn fast: 1.0 -> 0.05 at 2e-5 per mission step)
SB3_DQN_DECAY = 47_500
SB3_PPO = dict(learning_rate=3e-4, n_steps=128, batch_size=256, n_epochs=4, gamma=0.99, gae_lambda=0.95,
               ent_coef=0.01, clip_range=0.2)
#: total_timesteps handed to learn(): far beyond any budget, so the wall clock alone stops training
HORIZON = 10**9


def recipe_vec_env(s: Scenario, copies: int, adapter=MissionParallelEnv):
    """The tutorials' parameter-sharing recipe, unpatched: K drones x ``copies`` missions as one SB3 VecEnv."""
    import supersuit as ss

    env = ss.agent_indicator_v0(adapter(s))
    return ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), copies, num_cpus=0, base_class="stable_baselines3")


def indicator_rows(s: Scenario) -> np.ndarray:
    """(K, K) the agent-indicator tail SuperSuit appends to drone k's observation (its own function)."""
    from supersuit.utils.agent_indicator import change_observation

    space = MissionParallelEnv(s).observation_space("drone_0")
    n, K = space.shape[0], s.n_drones
    return np.stack([change_observation(np.zeros(n, space.dtype), space, (k, K))[n:] for k in range(K)])


def sb3_policy(model, s: Scenario):
    """``fn(env) -> actions (E, K)``: the shared SB3 network, greedy, each drone with its indicator."""
    tails = indicator_rows(s)
    K = s.n_drones

    def act(env: MissionEnv) -> np.ndarray:
        obs = env.observe()
        E, n = obs.shape
        x = np.empty((E, K, n + K), np.float32)
        x[:, :, :n] = obs[:, None, :]
        x[:, :, n:] = tails[None]
        a, _ = model.predict(x.reshape(E * K, n + K), deterministic=True)
        return np.asarray(a, np.int64).reshape(E, K)
    return act


def evaluate_sb3(s: Scenario, model, n: int, split: str) -> dict:
    return report_dict(summarize(s, "greedy", run_missions(s, eval_missions(s, n, split), sb3_policy(model, s))))


def train_sb3(algo: str, s: Scenario, seed: int, budget: float, eval_every: float, eval_missions_n: int,
              hidden: tuple[int, ...], copies: int) -> dict:
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(seed)  # python, numpy, torch; SB3's own seed= fails on SuperSuit's VecEnv (docs/peers.md)
    vec = recipe_vec_env(s, copies)
    # SuperSuit's SB3 wrapper cannot take a seed (its seed() and reset(seed=) fail; docs/peers.md), so the
    # gymnasium VecEnv under it seeds copy i with seed + i; learn()'s reset() then continues those generators
    vec.venv.reset(seed=seed)
    kw = dict(policy_kwargs=dict(net_arch=list(hidden)), device="cpu", verbose=0)
    if algo == "dqn":
        model = DQN("MlpPolicy", vec, exploration_fraction=SB3_DQN_DECAY / HORIZON, **SB3_DQN, **kw)
    else:
        model = PPO("MlpPolicy", vec, **SB3_PPO, **kw)
    model.action_space.seed(seed)
    K = s.n_drones
    validations: list[dict] = []
    best: dict = {}

    class WallClock(BaseCallback):
        """Stops at the budget; validates every eval_every seconds and keeps the best (as trainer/run.py)."""

        def _on_training_start(self) -> None:
            self.t0 = time.monotonic()
            self.next_eval = eval_every

        def _on_step(self) -> bool:
            wall = time.monotonic() - self.t0
            if wall >= self.next_eval:
                self.validate(wall)
                self.next_eval = (time.monotonic() - self.t0) + eval_every
            return time.monotonic() - self.t0 < budget

        def validate(self, wall: float) -> None:
            model.policy.set_training_mode(False)
            ev = {**evaluate_sb3(s, model, eval_missions_n, "valid"), "wall_time_s": round(wall, 3),
                  "env_steps": model.num_timesteps // K}
            validations.append(ev)
            score = (ev["success_rate"], -ev["mean_steps"])
            if not best or score >= best["score"]:  # later wins ties, as BestSnapshot
                best.update(score=score, ev=ev, weights={k: v.detach().clone() for k, v in model.policy.state_dict().items()})

    cb = WallClock()
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(total_timesteps=HORIZON, callback=cb)
    cb.validate(time.monotonic() - t0)  # the final policy competes too
    wall = time.monotonic() - t0
    model.policy.load_state_dict(best["weights"])
    test = evaluate_sb3(s, model, 500, "test")
    return {"eval": test, "wall_s": round(wall, 2), "env_steps": model.num_timesteps // K,
            "updates": int(getattr(model, "_n_updates", 0)), "selected": {k: best["ev"][k] for k in
                                                                        ("success_rate", "mean_steps", "wall_time_s", "env_steps")},
            "validations": validations}


def train_modn(s: Scenario, seed: int, budget: float, eval_every: float, eval_missions_n: int, profile: str) -> dict:
    from trainer.hyper import PROFILES
    from trainer.run import Budget, train

    h = dataclasses.replace(PROFILES[profile], seed=seed, eval_every_s=eval_every, eval_missions=eval_missions_n,
                            final_eval_missions=500)
    with tempfile.TemporaryDirectory() as tmp:
        summary = train(tmp + "/run", s, h, Budget(time_s=budget), progress=False)
    ev = summary["eval"]
    sel = ev["selected"]
    return {"eval": {k: ev[k] for k in ("policy", "missions", "success_rate", "mean_steps", "median_steps",
                                        "mean_energy_used")},
            "wall_s": summary["wall_time_s"], "env_steps": summary["env_steps"], "updates": summary["updates"],
            "selected": {"success_rate": sel.get("validation", {}).get("success_rate"),
                         "mean_steps": sel.get("validation", {}).get("mean_steps"),
                         "wall_time_s": sel.get("wall_time_s"), "env_steps": sel.get("env_steps")},
            "validations": summary["validations"]}


def train_cmd(args) -> None:
    from modn.alloc import tune_malloc
    from trainer.hyper import PROFILES

    tune_malloc()  # as `modn train` runs (modn/alloc.py)
    torch.set_num_threads(1)
    s = presets.apply_overrides(presets.get(args.scenario), args.set)
    label = args.scenario + "".join(f" {x}" for x in args.set)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            d = json.loads(line)
            done.add((d["scenario"], d["budget_s"], d["trainer"], d["seed"]))
    base = None  # random play and the planner on the 500 test missions, computed once if any cell runs
    hidden = PROFILES[args.profile].hidden
    for seed in range(args.seed0, args.seed0 + args.seeds):  # seed-major: every trainer gets seed 0 first
        for trainer in args.trainers:
            if (label, args.budget, trainer, seed) in done:
                print(f"skip {trainer} seed {seed} (in {out})", flush=True)
                continue
            base = base or baseline_reports(s, 500)
            t0, cpu0, load0 = time.monotonic(), time.process_time(), os.getloadavg()[0]
            if trainer == "modn":
                r = train_modn(s, seed, args.budget, args.eval_every, args.missions, args.profile)
            else:
                r = train_sb3(trainer, s, seed, args.budget, args.eval_every, args.missions, hidden, args.copies)
            row = {"scenario": label, "budget_s": args.budget, "trainer": trainer, "seed": seed,
                   "profile": args.profile, "hidden": list(hidden), "copies": args.copies if trainer != "modn" else None,
                   **r, "steps_per_s": round(r["env_steps"] / max(r["wall_s"], 1e-9), 1),
                   "planner": base["planner"], "random": base["random"], "cell_s": round(time.monotonic() - t0, 1),
                   # the machine is shared: CPU seconds this process got, and the 1-minute load before/after
                   "cpu_s": round(time.process_time() - cpu0, 1), "load": [round(load0, 1), round(os.getloadavg()[0], 1)]}
            with out.open("a") as f:
                f.write(json.dumps(row) + "\n")
            e = r["eval"]
            print(f"{label} {trainer} seed {seed}: {e['success_rate']:.1%} success, {e['mean_steps']:.2f} steps "
                  f"(planner {base['planner']['mean_steps']:.2f}), {r['env_steps']} mission steps in {r['wall_s']:.0f} s",
                  flush=True)


def table_cmd(args) -> None:
    rows = [json.loads(x) for x in Path(args.file).read_text().splitlines() if x.strip()]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["budget_s"]), {}).setdefault(r["trainer"], []).append(r)
    print(markdown_header(["scenario, budget", "trainer", "seeds", "greedy success per seed",
                           "mean steps per seed (x planner)", "first 100 % validation, s", "mission steps/s (median)",
                           "CPU s received per cell", "planner", "random"], align="llllllrlll"))
    for (scen, budget), by in groups.items():
        for trainer in ("modn", "dqn", "ppo"):
            rs = sorted(by.get(trainer, []), key=lambda r: r["seed"])
            if not rs:
                print(markdown_row([f"{scen}, {budget:g} s", _NAMES[trainer], 0, "not run"] + [""] * 6))
                continue
            p, rnd = rs[0]["planner"], rs[0]["random"]
            succ = " / ".join(f"{r['eval']['success_rate']:.0%}" for r in rs)
            steps = " / ".join(f"{r['eval']['mean_steps']:.2f} ({r['eval']['mean_steps'] / p['mean_steps']:.2f}x)" for r in rs)
            rate = statistics.median(r["steps_per_s"] for r in rs)
            first = " / ".join(_first_full(r) for r in rs)
            cpu = " / ".join(f"{r['cpu_s']:.0f}" if "cpu_s" in r else "?" for r in rs)
            print(markdown_row([f"{scen}, {budget:g} s", _NAMES[trainer], len(rs), succ, steps, first, f"{rate:.0f}", cpu,
                                f"{p['success_rate']:.0%}, {p['mean_steps']:.2f}",
                                f"{rnd['success_rate']:.0%}, {rnd['mean_steps']:.1f}"]))


def _first_full(row: dict) -> str:
    """Wall time of the first greedy validation at 100 % success (inside the budget), or 'never'."""
    hit = next((v for v in row["validations"] if v["success_rate"] >= 1.0 and v["wall_time_s"] <= row["budget_s"]), None)
    return f"{hit['wall_time_s']:.0f}" if hit else "never"


_NAMES = {"modn": "modn DQN", "dqn": "SB3 DQN (shared)", "ppo": "SB3 PPO (shared)"}


def load_adapter(path: str | None):
    """MissionParallelEnv, or the class of that name in an earlier copy of adapters/pettingzoo_env.py, for
    before/after numbers: ``git show REV:adapters/pettingzoo_env.py | sed 's/^from \\./from mission./' > /tmp/x/pz_before.py``,
    then ``PYTHONPATH=$PWD:/tmp/x ... adapter --adapter pz_before``."""
    if path is None:
        return MissionParallelEnv
    import importlib

    cls = importlib.import_module(path).MissionParallelEnv

    class Patched(cls):  # the hand patch: versions before render_mode lack the attribute SuperSuit reads
        render_mode = None
    return Patched


def adapter_cmd(args) -> None:
    s = presets.get(args.scenario)
    rng = np.random.default_rng(0)
    adapters = {"now": MissionParallelEnv}
    if args.adapter:
        adapters["before"] = load_adapter(args.adapter)

    def raw(adapter, n: int) -> float:
        env = adapter(s)
        env.reset(seed=0)
        acts = rng.integers(0, 10, size=(n, s.n_drones))
        t0 = time.perf_counter()
        for a in acts:
            if not env.agents:
                env.reset()
            env.step(dict(zip(env.possible_agents, a)))
        return n / (time.perf_counter() - t0)

    def recipe(adapter, n: int) -> float:
        vec = recipe_vec_env(s, 1, adapter)
        vec.venv.reset(seed=0)
        acts = rng.integers(0, 10, size=(n, vec.num_envs))
        t0 = time.perf_counter()
        for a in acts:
            vec.step(a)
        return n / (time.perf_counter() - t0)

    rates = {(name, way): [] for name in adapters for way in ("adapter", "recipe")}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(args.rounds):  # interleaved, so every column sees the same machine load
            for name, adapter in adapters.items():
                rates[name, "adapter"].append(raw(adapter, args.steps))
                rates[name, "recipe"].append(recipe(adapter, args.steps))
    med = {k: statistics.median(v) for k, v in rates.items()}
    for name in adapters:
        a, r = med[name, "adapter"], med[name, "recipe"]
        print(f"{args.scenario} {name:6s}: adapter {a:6.0f} mission steps/s, through the recipe {r:5.0f} mission steps/s "
              f"({a / r:.1f}x slower); medians of {args.rounds} rounds x {args.steps} steps", flush=True)
    if args.adapter:
        print(f"now / before: adapter {med['now', 'adapter'] / med['before', 'adapter']:.2f}x, "
              f"recipe {med['now', 'recipe'] / med['before', 'recipe']:.2f}x")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("train", help="modn vs SB3 DQN vs SB3 PPO on one scenario and budget")
    t.add_argument("--scenario", default="paper-fixed", help="scenario preset")
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="change one scenario field (repeatable)")
    t.add_argument("--budget", type=float, default=120, help="wall-clock seconds of training per cell")
    t.add_argument("--seeds", type=int, default=3, help="seeds per trainer")
    t.add_argument("--seed0", type=int, default=0, help="first seed")
    t.add_argument("--trainers", nargs="+", choices=("modn", "dqn", "ppo"), default=["modn", "dqn", "ppo"])
    t.add_argument("--profile", default="fast", help="modn's hyperparameter profile; its hidden widths are SB3's too")
    t.add_argument("--copies", type=int, default=4, help="missions in parallel in SB3's VecEnv (x K drones)")
    t.add_argument("--eval-every", type=float, default=10.0, help="seconds between greedy validations (all trainers)")
    t.add_argument("--missions", type=int, default=100, help="validation missions per greedy validation")
    t.add_argument("--out", required=True, help="JSON-lines file the cells are appended to (resumable)")
    tb = sub.add_parser("table", help="the markdown table of a train --out file")
    tb.add_argument("file")
    a = sub.add_parser("adapter", help="adapter steps/s alone and through the SuperSuit recipe")
    a.add_argument("--scenario", default="paper-fixed")
    a.add_argument("--rounds", type=int, default=5)
    a.add_argument("--steps", type=int, default=3000)
    a.add_argument("--adapter", default=None, metavar="MODULE",
                   help="measure MissionParallelEnv from this module instead (an earlier version, for before/after)")
    args = p.parse_args()
    {"train": train_cmd, "table": table_cmd, "adapter": adapter_cmd}[args.what](args)


if __name__ == "__main__":
    main()
