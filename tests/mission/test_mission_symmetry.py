"""The encoder's symmetry maps (docs/mission.md, "The encoder and its symmetries") against a
brute-force reference: build the mirrored or task-permuted world, encode it again, compare."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mission import Action, DISPLACEMENT, encode, presets
from mission import encoder
from mission.encoder import (MirrorRule, SegmentSpec, TaskRule, layout, mirror_actions, mirror_states,
                             permute_tasks, segments, task_permutation_columns)

CONFIGS = [(p, enc, reach) for p in ("paper-random", "tiny", "grid-8") for enc in ("scaled", "onehot")
           for reach in (False, True)]


def world(s, shape, rng):
    """Random worlds (not only reachable ones): cells, last actions, remaining, batteries."""
    n = s.grid_size
    return dict(task_xy=rng.integers(0, n, shape + (s.n_tasks, 2)), drone_xy=rng.integers(0, n, shape + (s.n_drones, 2)),
                last_action=rng.integers(0, len(Action), shape + (s.n_drones,)),
                remaining=rng.integers(0, s.task_length + 1, shape + (s.n_tasks,)),
                battery=rng.uniform(-1.5 * s.battery, 1.5 * s.battery, shape + (s.n_drones,)))


def encoded(s, w):
    return encode(s, w["task_xy"], w["drone_xy"], w["last_action"], w["remaining"], w["battery"])


def scenario(name, enc, reach):
    return presets.get(name).replace(action_encoding=enc, reach_features=reach)


def test_mirrored_action_is_the_transposed_displacement():
    for a in Action:
        m = Action(int(mirror_actions(int(a))))
        assert tuple(DISPLACEMENT[m]) == tuple(DISPLACEMENT[a][::-1])
        assert (m in (Action.HOVER, Action.EXECUTE)) == (a in (Action.HOVER, Action.EXECUTE))
    np.testing.assert_array_equal(mirror_actions(mirror_actions(np.arange(len(Action)))), np.arange(len(Action)))


@pytest.mark.parametrize("name, enc, reach", CONFIGS)
def test_mirror_states_equals_encoding_the_mirrored_world(name, enc, reach):
    s = scenario(name, enc, reach)
    rng = np.random.default_rng(11)
    w = world(s, (3, 50), rng)
    mirrored = dict(w, task_xy=w["task_xy"][..., ::-1], drone_xy=w["drone_xy"][..., ::-1],
                    last_action=mirror_actions(w["last_action"]))
    obs, want = encoded(s, w), encoded(s, mirrored)
    got = mirror_states(s, obs)
    assert got.dtype == np.float32 and got.shape == obs.shape
    np.testing.assert_array_equal(got, want)
    assert not np.array_equal(obs, want)                          # the mirror does change states
    where = rng.random((3, 50)) < 0.5
    part = mirror_states(s, obs, where)
    np.testing.assert_array_equal(part[where], want[where])
    np.testing.assert_array_equal(part[~where], obs[~where])
    np.testing.assert_array_equal(mirror_states(s, got), obs)      # its own inverse


@pytest.mark.parametrize("name, enc, reach", CONFIGS)
def test_permute_tasks_equals_encoding_the_permuted_world(name, enc, reach):
    s = scenario(name, enc, reach)
    rng = np.random.default_rng(12)
    w = world(s, (4, 40), rng)
    perm = np.argsort(rng.random((4, 40, s.n_tasks)), axis=-1)   # slot i <- task perm[i]
    permuted = dict(w, task_xy=np.take_along_axis(w["task_xy"], perm[..., None], axis=-2),
                    remaining=np.take_along_axis(w["remaining"], perm, axis=-1))
    want = encoded(s, permuted)
    np.testing.assert_array_equal(permute_tasks(s, encoded(s, w), perm), want)
    cols = task_permutation_columns(s, perm)
    assert cols.shape == (4, 40, encoder.obs_size(s))
    if s.n_tasks > 1:
        assert not np.array_equal(encoded(s, w), want)


def test_every_segment_declares_both_symmetries():
    for name, enc, reach in CONFIGS:
        for spec, _ in segments(scenario(name, enc, reach)):
            assert isinstance(spec.mirror, MirrorRule) and isinstance(spec.tasks, TaskRule), spec.name


@pytest.fixture
def fresh_caches():
    """The encoder caches sizes and maps per scenario: drop what a patched SEGMENTS left behind."""
    def clear():
        encoder.obs_size.cache_clear()
        encoder._mirror_maps.cache_clear()
    clear()
    yield
    clear()


def test_a_segment_without_a_declared_symmetry_is_refused(monkeypatch, fresh_caches):
    s = presets.get("paper-random")
    fake = SegmentSpec("wind", lambda s: s.n_drones, lambda s: "m/s / 10", -1.0, 1.0,
                       mirror=None, tasks=TaskRule.INVARIANT)
    monkeypatch.setattr(encoder, "SEGMENTS", encoder.SEGMENTS + (fake,))
    with pytest.raises(TypeError, match="'wind' declares no mirror symmetry"):
        layout(s)
    declared = dataclasses.replace(fake, mirror=MirrorRule.INVARIANT)
    monkeypatch.setattr(encoder, "SEGMENTS", encoder.SEGMENTS[:-1] + (dataclasses.replace(declared, tasks=None),))
    with pytest.raises(TypeError, match="'wind' declares no task-permutation symmetry"):
        mirror_states(s, np.zeros((1, 100), np.float32))
    # a rule that cannot fit the segment's size is refused too
    monkeypatch.setattr(encoder, "SEGMENTS", encoder.SEGMENTS[:-1] + (dataclasses.replace(declared, tasks=TaskRule.TASK_PAIRS),))
    with pytest.raises(ValueError, match="'wind' of size 4 does not fit"):
        layout(s)


def test_a_wrongly_declared_segment_fails_the_brute_force_check(monkeypatch, fresh_caches):
    """The brute-force comparison is what catches a declared but wrong rule."""
    s = presets.get("paper-random")
    specs = tuple(dataclasses.replace(sp, mirror=MirrorRule.INVARIANT) if sp.name == "drone_cells" else sp
                  for sp in encoder.SEGMENTS)
    monkeypatch.setattr(encoder, "SEGMENTS", specs)
    w = world(s, (20,), np.random.default_rng(3))
    mirrored = dict(w, task_xy=w["task_xy"][..., ::-1], drone_xy=w["drone_xy"][..., ::-1],
                    last_action=mirror_actions(w["last_action"]))
    assert not np.array_equal(mirror_states(s, encoded(s, w)), encoded(s, mirrored))
