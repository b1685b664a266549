"""modn distill's default loss: the teacher's greedy action on DAgger states (trainer/distill.py)."""
import numpy as np
import pytest
import torch

from mission import presets
from mission.errors import InputError
from trainer.distill import DistillSettings, _loss, _q, distill, visited_states
from trainer.qnet import StackedQNet


def test_the_imitate_loss_is_the_cross_entropy_on_the_teachers_greedy_action():
    g = torch.Generator().manual_seed(0)
    q, t = torch.randn(2, 5, 10, generator=g), torch.randn(2, 5, 10, generator=g)
    got = _loss(q, t, torch.softmax(t, -1), DistillSettings())
    want = sum(torch.nn.functional.cross_entropy(q[k], t[k].argmax(-1)) for k in range(2))
    assert torch.isclose(got, want)
    # the Q-regression loss is a different number on the same inputs
    assert not torch.isclose(_loss(q, t, torch.softmax(t, -1), DistillSettings(loss="q")), want)


def test_an_unknown_loss_is_refused_by_name():
    with pytest.raises(InputError, match="--loss must be one of imitate, q"):
        distill(presets.get("tiny"), StackedQNet(2, 10, (8,)), DistillSettings(loss="mse"))


@pytest.mark.slow
def test_an_imitating_student_learns_its_teachers_greedy_choices():
    s = presets.get("tiny")
    torch.manual_seed(3)
    obs_size = visited_states(s, 1, np.random.default_rng(0), None, 0.0).shape[1]
    teacher = StackedQNet(s.n_drones, obs_size, (32, 32))
    cfg = DistillSettings(hidden=(16, 16), rounds=1, states_per_round=2000, steps_per_round=200, seed=1)
    student, record = distill(s, teacher, cfg)
    assert record["settings"]["loss"] == "imitate" and len(record["rounds"]) == 2
    fresh = visited_states(s, 2000, np.random.default_rng(9), student, 0.7)
    agree = float((_q(student, fresh).argmax(-1) == _q(teacher, fresh).argmax(-1)).mean())
    untrained = StackedQNet(s.n_drones, obs_size, (16, 16))
    before = float((_q(untrained, fresh).argmax(-1) == _q(teacher, fresh).argmax(-1)).mean())
    assert agree >= 0.9 and agree > before + 0.2, (agree, before)
