"""DAgger against the optimum expert (trainer/imitate.py): it learns the optimum, resumes bit for bit,
and a scenario its expert cannot teach is refused before anything is written."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mission import MissionEnv, presets
from mission.errors import InputError
from trainer.checkpoint import load_checkpoint
from trainer.hyper import PROFILES
from trainer.imitate import Demonstrations, ImitationTrainer
from trainer.run import Budget, train

TINY = presets.get("tiny")
HYPER = dataclasses.replace(PROFILES["imitate"], num_envs=4, batch_size=16, psi=2, buffer_size=2000, window=5,
                            eval_missions=8, final_eval_missions=8, eval_every_s=1e9, checkpoint_every_s=1e9,
                            hidden=(32, 32), expert_decay=400.0)


def test_dagger_learns_the_optimum_of_paper_fixed_quickly(tmp_path):
    h = dataclasses.replace(HYPER, num_envs=16, batch_size=128, hidden=(64, 64), replay_ratio=0.5, expert_decay=2000.0,
                            eval_missions=1, final_eval_missions=1)
    summary = train(tmp_path / "r", presets.get("paper-fixed"), h, Budget(env_steps=6000), progress=False)
    assert summary["eval"]["success_rate"] == 1.0 and summary["eval"]["mean_steps"] == 8.0  # the optimum


def test_labels_are_the_experts_and_the_expert_share_falls_to_zero():
    tr = ImitationTrainer(TINY, HYPER)
    assert tr.beta == 1.0
    expert = tr.expert.actions(tr.env)
    tr.step()
    np.testing.assert_array_equal(tr.data.labels[:4], expert)  # the state before the step, the expert's actions
    tr.transitions = 400
    assert tr.beta == 0.0


def test_learner_ties_relabel_only_joint_actions_proven_optimal():
    """A row keeps the expert's label unless the networks' own greedy joint action was flown from it
    and the optimum left then fell by exactly one: every label is an optimal joint first action."""
    from mission.expert import OptimumExpert

    s = presets.get("paper-random")
    h = dataclasses.replace(HYPER, ties="learner", eps_start=0.1, eps_floor=0.1, ema=0.0, expert_workers=0,
                            num_envs=8, hidden=(64, 64))
    tr = ImitationTrainer(s, h)
    while tr.transitions < 3000:  # long enough that the networks' greedy choices are often optimal
        tr.step()
    seen = []
    for _ in range(40):
        seen.append((tr.env.get_state(), tr.data.pos))
        tr.step()
    tr.step()  # settles the last rows
    assert tr.relabelled > 0
    env, expert, own = MissionEnv(s, num_envs=h.num_envs, autoreset=False), OptimumExpert(s), 0
    for state, pos in seen:
        rows = pos + np.arange(h.num_envs)
        env.set_state(state)
        before, theirs = expert.label(env)
        _, _, done, _, _ = env.step(tr.data.labels[rows])
        after = np.where(done, 0, expert.label(env)[0])
        np.testing.assert_array_equal(after, before - 1)  # the optimum left fell by one: an optimal action
        own += int((tr.data.labels[rows] != theirs).any(axis=1).sum())
    assert own > 0  # some labels are the learner's own pick among the ties, not the expert's


def test_the_expert_process_changes_nothing_but_the_wall_time():
    h = dataclasses.replace(HYPER, ties="learner", ema=0.9)
    a, b = (ImitationTrainer(presets.get("paper-random"), dataclasses.replace(h, expert_workers=w)) for w in (0, 1))
    assert a.labeller.proc is None and b.labeller.proc is not None
    for _ in range(40):
        a.step(), b.step()
    for k, v in a.policy.state_dict().items():
        torch.testing.assert_close(v, b.policy.state_dict()[k], rtol=0, atol=0)
    np.testing.assert_array_equal(a.data.labels, b.data.labels)
    b.labeller.close()


@pytest.mark.parametrize("num_envs", [1, 5])
def test_rollout_labels_split_with_a_second_process_change_nothing_but_the_wall_time(num_envs):
    """The worker labels the last missions, the trainer the first ones, split anywhere (every split of
    an odd E, and E = 1 where the worker labels all): labels, networks and solve counts as if one
    process did it all."""
    h = dataclasses.replace(HYPER, expert="rollout", num_envs=num_envs, greedy_envs=0, expert_decay=40.0)
    s = presets.get("density-6")
    a, b = (ImitationTrainer(s, dataclasses.replace(h, expert_workers=w)) for w in (0, 1))
    assert a.labeller.proc is None and b.labeller.split
    for i in range(12):
        b.labeller.kept = i % num_envs  # whatever the timing-driven split would pick
        a.step(), b.step()
    np.testing.assert_array_equal(a.data.labels, b.data.labels)
    for k, v in a.policy.state_dict().items():
        torch.testing.assert_close(v, b.policy.state_dict()[k], rtol=0, atol=0)
    assert a.labeller.solves == b.labeller.solves == 12 * num_envs
    b.labeller.close()


def test_a_dead_expert_process_is_a_clear_error_not_a_hang():
    tr = ImitationTrainer(presets.get("density-6"), dataclasses.replace(HYPER, expert="rollout"))
    tr.labeller.proc.kill()
    tr.labeller.proc.join(timeout=5)
    with pytest.raises(RuntimeError, match="second process ended.*--expert-workers 0"):
        for _ in range(3):  # the first send may still reach the pipe's buffer
            tr.step()
    tr.labeller.close()


def test_the_split_follows_the_measured_times():
    """Rows cost 10 ms on both sides and the trainer was busy 40 ms with gradient steps: of 16 rows the
    worker takes 10 so both finish together; a trainer with no other work keeps half; the worker
    always keeps at least one row."""
    from trainer.expert_worker import ExpertLabeller

    lab = ExpertLabeller(TINY, None, 0)
    lab._rebalance(16, 8, own=0.08, worker=0.08, busy=0.04)
    assert lab.kept == 6
    lab = ExpertLabeller(TINY, None, 0)
    lab._rebalance(16, 8, own=0.08, worker=0.08, busy=0.0)
    assert lab.kept == 8
    lab._rebalance(16, 8, own=0.0, worker=10.0, busy=0.0)
    assert 0 <= lab.kept <= 15
    lab = ExpertLabeller(TINY, None, 0)
    lab._rebalance(16, 0, own=0.0, worker=0.16, busy=5.0)
    assert lab.kept == 0


def test_demonstrations_ring_wraps_and_round_trips():
    d = Demonstrations(5, 2, 3)
    for i in range(7):
        d.add(np.full((1, 2), i, np.float32), np.full((1, 3), i % 10))
    assert d.size == 5 and d.pos == 2 and sorted(d.obs[:, 0].tolist()) == [2, 3, 4, 5, 6]
    obs, labels = d.sample(32, np.random.default_rng(0))
    assert obs.shape == (32, 2) and labels.shape == (3, 32) and (labels == obs[:, 0].astype(int)).all()
    e = Demonstrations(5, 2, 3)
    e.load_state(d.state())
    np.testing.assert_array_equal(e.obs, d.obs)
    assert (e.pos, e.size) == (d.pos, d.size)


@pytest.mark.slow
def test_dagger_resume_is_exact(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(straight, TINY, HYPER, Budget(env_steps=800), progress=False)
    train(split, TINY, HYPER, Budget(env_steps=400), progress=False)
    train(split, None, None, Budget(env_steps=800), resume=True, progress=False)
    a = load_checkpoint(straight, with_train_state=True)
    b = load_checkpoint(split, with_train_state=True)
    assert a.provenance["updates"] == b.provenance["updates"] > 0
    for k, v in a.train_state["policy"].items():
        torch.testing.assert_close(v, b.train_state["policy"][k], rtol=0, atol=0)
    torch.testing.assert_close(a.train_state["demonstrations"]["obs"], b.train_state["demonstrations"]["obs"], rtol=0, atol=0)


def test_an_expert_that_cannot_teach_the_scenario_refuses_before_writing(tmp_path):
    with pytest.raises(InputError, match="--expert planner"):
        train(tmp_path / "r", presets.get("grid-8"), dataclasses.replace(HYPER, expert="optimum"), Budget(env_steps=10),
              progress=False)
    assert not (tmp_path / "r").exists()


def test_modn_train_names_the_alternative_and_exits_2(tmp_path, capsys):
    from modn.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["train", "--scenario", "density-6", "--expert", "optimum", "--steps", "10", "--out", str(tmp_path / "r"),
              "--no-progress"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "--expert planner" in err and "--profile fast" in err and not (tmp_path / "r").exists()


@pytest.mark.parametrize("name, expert", [("tiny", "optimum"), ("paper-random", "optimum"), ("density-6", "rollout"),
                                          ("density-10", "rollout"), ("grid-6", "planner")])
def test_the_default_expert_is_the_strongest_that_fits_and_the_run_records_it(name, expert):
    from trainer.imitate import choose_expert
    from trainer.run import check_method, describe_expert

    s = presets.get(name)
    assert choose_expert(s)[0] == expert
    assert check_method(s, HYPER).expert == expert  # what config.json records and a resume reuses
    assert describe_expert(s, HYPER).startswith(f"expert: {expert} (--expert auto: ")
    assert check_method(s, dataclasses.replace(HYPER, expert="planner")).expert == "planner"  # a named expert stays


def test_the_default_command_trains_a_fleet_beyond_the_optimum_and_says_with_what(tmp_path, capsys):
    import json

    from modn.cli import main

    main(["train", "--scenario", "density-6", "--steps", "64", "--out", str(tmp_path / "r"), "--no-progress",
          "--eval-missions", "4", "--final-eval-missions", "4"])
    err = capsys.readouterr().err
    assert "expert: rollout (--expert auto: 6 drones and 6 tasks are beyond the optimum's exact search" in err
    assert json.loads((tmp_path / "r" / "config.json").read_text())["hyper"]["expert"] == "rollout"


def test_the_default_expert_refuses_a_battery_that_binds_and_names_dqn():
    from trainer.imitate import choose_expert

    with pytest.raises(InputError, match="battery binds.*--profile fast"):
        choose_expert(presets.get("paper-random").replace(battery=40.0))


def test_the_rollout_expert_teaches_a_fleet_too_large_for_the_optimum():
    """6 drones, 6 random tasks on 6x6 (a user's scenario the optimum refuses): rollout labels it,
    its labels are multiagent rollout over the planner, and every label is a valid action."""
    from mission.baselines import planner_policy
    from mission.expert import check_expert
    from mission.rollout import rollout_policy

    s = dataclasses.replace(presets.get("paper-random"), name="user-6", grid_size=6, n_drones=6, n_tasks=6)
    with pytest.raises(InputError, match="--expert rollout"):
        check_expert(s)
    tr = ImitationTrainer(s, dataclasses.replace(HYPER, expert="rollout"))
    expected = rollout_policy(planner_policy)(tr.env)
    tr.step()
    np.testing.assert_array_equal(tr.data.labels[:4], expected)
    assert tr.labeller.solves == 4
