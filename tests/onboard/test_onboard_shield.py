"""The shield: clips moves across the edge as the grid world does, vetoes dipping under the return reserve + margin, and
keeps any policy (random weights, adversarial actions) able to get home, over random states."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mission import Action, MissionEnv, Scenario, presets
from mission.grid import DISPLACEMENT
from onboard.shield import Shield, Verdict, default_margin, shield_actions

scenarios = st.builds(
    lambda n, k, b, ph, pf, pe, clip: Scenario(name="prop", grid_size=n, n_drones=k, n_tasks=1, task_length=100, battery=b,
                                               p_hover=ph, p_forward=pf, p_execute=pe, clip_energy=clip),
    # p_forward > 0: with free diagonals mission's home_actions can cycle between tied routes (reported)
    st.integers(2, 8), st.integers(1, 4), st.floats(20, 2000), st.floats(0.5, 6), st.floats(0.1, 6),
    st.floats(0, 5), st.sampled_from(["flown", "full"]))


def test_vetoes_name_their_reason():
    s = presets.get("paper-fixed")
    sh = Shield(s)
    # across the edge: what the grid world flies (fully clipped = hover; a clipped diagonal = straight)
    assert sh.filter([0, 0], 1800, int(Action.UP_LEFT)) == (int(Action.HOVER), Verdict.CLIPPED)
    assert sh.filter([0, 2], 1800, int(Action.UP_LEFT)) == (int(Action.UP), Verdict.CLIPPED)
    assert sh.filter([2, 2], 1800, int(Action.UP)) == (int(Action.UP), Verdict.POLICY)
    tight = s.return_energy_table[2 * 5 + 2] + sh.margin + 0.1  # moving away would dip below the reserve
    action, verdict = sh.filter([2, 2], tight, int(Action.UP_LEFT))
    assert verdict is Verdict.RESERVE and action == s.home_actions[2 * 5 + 2]
    assert sh.filter([4, 4], 0.0, int(Action.HOVER)) == (int(Action.HOVER), Verdict.POLICY)  # parked at the base


@settings(max_examples=40, deadline=None)
@given(scenarios, st.integers(0, 2**31 - 1), st.floats(0, 10))
def test_any_policy_keeps_the_reserve_and_gets_home(s, seed, margin):
    """From any state that meets the reserve, adversarial random actions through the shield
    never take a drone below B_R + margin, and the homeward moves then land it above 0."""
    rng = np.random.default_rng(seed)
    env = MissionEnv(s, num_envs=8, autoreset=False)
    env.reset(seed=seed)
    for e in range(env.num_envs):
        env.place(e, rng.integers(0, s.grid_size, size=(s.n_drones, 2)))
    need = env.return_energy() + margin
    env.battery[:] = need + rng.uniform(0, 3 * s.p_hover + 1, size=need.shape)  # just above the reserve
    for _ in range(30):
        wanted = rng.integers(0, 10, size=(8, s.n_drones))
        executed, _ = shield_actions(s, env.pos, env.battery, wanted, margin)
        assert np.all(np.all((env.pos + DISPLACEMENT[executed] >= 0) & (env.pos + DISPLACEMENT[executed] < s.grid_size), axis=-1))
        env.step(executed)
        assert np.all(env.battery >= env.return_energy() + margin - 1e-9)
    for _ in range(2 * s.grid_size):  # the vetoed drone's road: the cheapest flight home
        home = s.home_actions[env.pos[..., 0] * s.grid_size + env.pos[..., 1]]
        env.step(home)
    assert np.all(env.pos == s.base_xy)
    assert np.all(env.battery >= margin - 1e-9)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["tiny", "paper-fixed", "density-6"]))
@pytest.mark.slow
def test_random_weight_networks_stay_above_reserve(seed, name):
    """A policy from random weights (the bundle's layer layout, numpy) flown through the shield
    from random start batteries: no drone ever dips under its return reserve."""
    s = presets.get(name).replace(battery=120.0)  # a small battery, so the reserve binds
    rng = np.random.default_rng(seed)
    from mission.encoder import obs_size
    sizes = (obs_size(s), 64, 64, 10)
    layers = [(rng.normal(0, 1 / np.sqrt(a), (s.n_drones, a, b)), rng.normal(0, 0.1, (s.n_drones, 1, b)))
              for a, b in zip(sizes[:-1], sizes[1:])]
    env = MissionEnv(s, num_envs=16, autoreset=False)
    obs, _ = env.reset(seed=seed)
    margin = default_margin(s)
    for _ in range(s.max_steps):
        x = np.broadcast_to(obs[None], (s.n_drones,) + obs.shape)
        for i, (w, b) in enumerate(layers):
            x = x @ w + b
            x = np.maximum(x, 0) if i < 2 else x
        greedy = x.argmax(-1).T  # (E, K)
        executed, _ = shield_actions(s, env.pos, env.battery, greedy, margin)
        obs, *_, info = env.step(executed)
        live = info["active"][:, None] | info["ended"][:, None]
        assert np.all((env.battery >= env.return_energy() + margin - 1e-9) | ~live)
        if not env.active.any():
            break
