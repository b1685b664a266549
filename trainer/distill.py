"""A small student network per drone, trained from a teacher (docs/embedded.md, "Students").

The teacher is a trained bundle's fleet of Q-networks (128 x 128 by default at paper-fixed);
the student is the same kind of network, smaller (e.g. 16 x 16: 0.9 k multiply-adds), so
that a decision fits a flight controller's Lua budget or a few thousand instructions of C.
The data is gathered as DAgger gathers it (Ross et al. 2011): states visited by random play,
the planner and the teacher first, then, round after round, the states the student's own
greedy policy visits, each labelled by the teacher.

Two losses (``DistillSettings.loss``):
* ``imitate`` (default): the cross-entropy of the student's 10 outputs (as logits) against the
  teacher's greedy action, as the default training learns from the optimum (trainer/imitate.py).
  Only the argmax is flown, so the student's outputs are scores, not the teacher's values.
* ``q``: policy distillation (Rusu et al. 2016): the squared Q error, its action-centred part
  weighted up, plus a cross-entropy on the teacher's soft greedy action. On the trained
  paper-fixed teacher a 16 x 16 student reached 64 % agreement this way and was refused.
The student is judged by the command, on held-out missions, against the teacher (trainer/evaluate.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mission import MissionEnv, Scenario
from mission.baselines import planner_policy
from mission.errors import InputError

from .qnet import StackedQNet

#: what the student learns: the teacher's greedy action (DAgger imitation) or its Q-values
LOSSES = ("imitate", "q")


@dataclass(frozen=True)
class DistillSettings:
    hidden: tuple[int, ...] = (16, 16)
    rounds: int = 4              # DAgger rounds after the first fit on teacher/random/planner states
    states_per_round: int = 20_000
    steps_per_round: int = 1500  # Adam steps per round, batch below
    batch: int = 1024
    lr: float = 3e-3
    ce_weight: float = 1.0       # the greedy action's cross-entropy beside the squared Q error
    centred_weight: float = 10.0  # the squared error of Q minus its mean over actions
    temperature: float = 0.05    # of the teacher's soft greedy action, in Q units
    loss: str = "imitate"        # LOSSES: cross-entropy on the teacher's greedy action, or Q regression
    seed: int = 0

    def check(self) -> None:
        if self.loss not in LOSSES:
            raise InputError(f"--loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if not self.hidden or any(int(h) < 1 or int(h) != h for h in self.hidden):
            raise InputError(f"--hidden must be positive integers, e.g. 16,16; got {','.join(map(str, self.hidden))}")
        for name in ("rounds", "states_per_round", "steps_per_round", "batch"):
            if getattr(self, name) < (0 if name == "rounds" else 1):
                raise InputError(f"distill {name} must be >= 1, got {getattr(self, name)}")


def _q(net: StackedQNet, obs: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return net(torch.from_numpy(np.ascontiguousarray(obs, np.float32))).numpy()  # (K, n, 10)


def visited_states(s: Scenario, n: int, rng: np.random.Generator, actor: StackedQNet | None,
                   p_actor: float) -> np.ndarray:
    """(n, obs) states of missions flown by a per-step mix: ``actor``'s greedy action with
    probability ``p_actor``, else random play or the planner (half each)."""
    envs = min(200, n)
    env = MissionEnv(s, num_envs=envs)
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    out = []
    for _ in range(-(-n // envs)):
        out.append(obs)
        random_a = rng.integers(0, 10, size=(envs, s.n_drones))
        mixed = np.where(rng.random((envs, s.n_drones)) < 0.5, random_a, planner_policy(env))
        if actor is not None:
            greedy = _q(actor, obs).argmax(-1).T
            mixed = np.where(rng.random((envs, s.n_drones)) < p_actor, greedy, mixed)
        obs, *_ = env.step(mixed)
    return np.concatenate(out)[:n].astype(np.float32)


def _loss(q: torch.Tensor, t: torch.Tensor, soft: torch.Tensor, cfg: DistillSettings) -> torch.Tensor:
    """(K, B, 10) student outputs, teacher Q-values and the teacher's soft greedy action -> the loss."""
    if cfg.loss == "imitate":  # the teacher's greedy action as the class, as trainer.imitate.imitation_loss
        return torch.nn.functional.cross_entropy(q.reshape(-1, q.shape[-1]), t.argmax(-1).reshape(-1)) * q.shape[0]
    # the values, and (weighted up) their differences across actions, which are what the argmax reads
    mse = ((q - t) ** 2).mean() + cfg.centred_weight * (((q - q.mean(-1, keepdim=True)) - (t - t.mean(-1, keepdim=True))) ** 2).mean()
    ce = -(soft * torch.log_softmax(q / cfg.temperature, dim=-1)).sum(-1).mean()
    return mse + cfg.ce_weight * ce


def _fit(student: StackedQNet, obs: np.ndarray, q_t: np.ndarray, cfg: DistillSettings, gen: torch.Generator) -> float:
    x, y = torch.from_numpy(obs), torch.from_numpy(q_t)        # (n, obs), (K, n, 10)
    soft = torch.softmax(y / cfg.temperature, dim=-1)
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps_per_round)
    loss = torch.zeros(())
    for _ in range(cfg.steps_per_round):
        i = torch.randint(0, len(x), (min(cfg.batch, len(x)),), generator=gen)
        loss = _loss(student(x[i]), y[:, i], soft[:, i], cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return float(loss.detach())


def distill(s: Scenario, teacher: StackedQNet, cfg: DistillSettings = DistillSettings(), log=None) -> tuple[StackedQNet, dict]:
    """The student fleet and a record of its training (states, rounds, losses, agreement)."""
    cfg.check()
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng([cfg.seed, 0x64697374])
    teacher.eval()
    student = StackedQNet(s.n_drones, teacher.obs_size, tuple(int(h) for h in cfg.hidden))
    data = [visited_states(s, cfg.states_per_round, rng, teacher, 0.5)]
    history = []
    for r in range(cfg.rounds + 1):
        obs = np.concatenate(data)
        loss = _fit(student, obs, _q(teacher, obs), cfg, gen)
        fresh = visited_states(s, cfg.states_per_round, rng, student, 0.7)  # where the student flies
        agree = float((_q(student, fresh).argmax(-1) == _q(teacher, fresh).argmax(-1)).mean())
        history.append({"round": r, "states": len(obs), "loss": loss, "greedy_agreement_on_new_states": agree})
        if log:
            log(f"distill round {r}: {len(obs)} states, loss {loss:.3g}, agreement on new student states {agree:.2%}")
        data.append(fresh)
    return student, {"settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
                     "rounds": history}
