"""Quantisation-aware fine-tuning: a fleet of networks whose weights lie on the int8 grid
(docs/embedded.md, "Quantisation-aware fine-tuning"). Base station only (torch).

Post-training rounding of a trained paper-fixed policy to int8 keeps 99.5-99.8 % of its
greedy choices: the float policy's margins need ~12-bit weights. Here the network the device
runs is trained instead. Every weight is an integer q in [-127, 127] times its output
channel's scale s_w, the scales fixed (int8.weight_scales of the teacher, so the grid is
the one post-training quantisation uses); the integers start from GPTQ's and move by
straight-through rounding (Bengio et al. 2013: the forward pass uses round(v), the gradient
flows to v as if it had not been rounded). The inputs and hidden activations are
fake-quantised as the device does (int16, one scale per layer input). The loss keeps the
teacher's Q-values and, weighted up, its greedy action ahead of the others by a share of the
teacher's own margin, on states of random play, the planner and the teacher's flights, then
(DAgger, Ross et al. 2011) on the states the fine-tuned network itself flies into.
The result is a float network whose weights are the dequantised integers: what
export/quantise.py writes into a bundle, so ONNX, numpy, C and int8 all run it.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from mission import Scenario
from mission.errors import InputError

from .targets import int8


@dataclass(frozen=True)
class FineTuneSettings:
    states: int = 40_000          # training states of the first round (random / planner / teacher mix)
    rounds: int = 1               # DAgger rounds on the fine-tuned network's own states after the first
    round_states: int = 20_000    # states added each round
    steps: int = 1500             # Adam steps per round
    batch: int = 1024
    lr: float = 3e-3              # on the weights in integer units (Adam: ~lr per step)
    lr_bias: float = 1e-4         # on the biases in Q units
    margin: float = 0.5           # the greedy action must lead by this share of the teacher's top-two gap
    rank_weight: float = 10.0     # of that hinge beside the squared Q error
    val_states: int = 5000        # checkpoint selection (teacher flips), drawn apart from the training states
    every: int = 250              # steps between checkpoint evaluations
    threads: int = 1              # torch CPU threads (tiny networks; as trainer.hyper's default)
    seed: int = 0

    def check(self) -> None:
        for name in ("states", "round_states", "steps", "batch", "val_states", "every", "threads"):
            if getattr(self, name) < 1:
                raise InputError(f"fine-tune {name} must be >= 1, got {getattr(self, name)}")
        if self.rounds < 0 or self.seed < 0:
            raise InputError(f"fine-tune rounds and seed must be >= 0, got {self.rounds} and {self.seed}")
        if not (self.lr > 0 and self.lr_bias >= 0 and 0 <= self.margin <= 1 and self.rank_weight >= 0):
            raise InputError("fine-tune lr > 0, lr_bias >= 0, margin in [0, 1] and rank_weight >= 0 are required")


@dataclass
class Grid:
    """The int8 grid of a fleet: per drone, per layer, one weight scale per output channel."""
    weight_scales: list[list[np.ndarray]]     # [drone][layer] (out,) float64
    act_scales: list[list[float]]             # [drone][hidden layer] the int16 step of its output
    inv_in_scale: float                       # float32 1 / the input's int16 step (shared by the drones)


def make_grid(layers: dict[int, list], calib: np.ndarray) -> Grid:
    """The scales int8.quantise would choose for these (teacher) networks on ``calib``."""
    inv = int8.input_inv_scale(calib)
    ws, acts = [], []
    for d in sorted(layers):
        x, w_s, a_s = np.asarray(calib, np.float64), [], []
        for i, (w, b) in enumerate(layers[d]):
            w_s.append(int8.weight_scales(w.astype(np.float64), x))
            if i < len(layers[d]) - 1:
                x = np.maximum(x @ w + b, 0.0)
                a_s.append(max(float(x.max()), 1e-12) / int8.ACT_MAX)
        ws.append(w_s)
        acts.append(a_s)
    return Grid(ws, acts, inv)


def _ste_round(v: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    return (torch.clamp(torch.round(v), lo, hi) - v).detach() + v


class GridNet(torch.nn.Module):
    """(K, in, out) integer-valued weights (straight through) x fixed scales; fake-quantised activations."""

    def __init__(self, init_int: list[np.ndarray], biases: list[np.ndarray], grid: Grid):
        super().__init__()
        self.grid = grid
        self.v = torch.nn.ParameterList([torch.nn.Parameter(torch.tensor(q, dtype=torch.float32)) for q in init_int])
        self.b = torch.nn.ParameterList([torch.nn.Parameter(torch.tensor(b, dtype=torch.float32)[:, None, :])
                                         for b in biases])
        n = len(init_int)
        self.s_w = [torch.tensor(np.stack([grid.weight_scales[d][i] for d in range(len(grid.weight_scales))]),
                                 dtype=torch.float32)[:, None, :] for i in range(n)]       # (K, 1, out)
        self.s_a = [torch.tensor([grid.act_scales[d][i] for d in range(len(grid.act_scales))],
                                 dtype=torch.float32)[:, None, None] for i in range(n - 1)]  # (K, 1, 1)

    def int_weights(self) -> list[np.ndarray]:
        """The integers the device holds: (K, in, out) int8 per layer."""
        return [np.clip(np.round(v.detach().numpy()), -int8.W_MAX, int8.W_MAX).astype(np.int8) for v in self.v]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, in): the device's dequantised int16 input -> Q (K, B, 10)."""
        h = x.expand(len(self.b[0]), *x.shape)
        for i, (v, b) in enumerate(zip(self.v, self.b)):
            z = torch.baddbmm(b, h, _ste_round(v, -int8.W_MAX, int8.W_MAX) * self.s_w[i])
            if i == len(self.v) - 1:
                return z
            s = self.s_a[i]
            h = _ste_round(torch.relu(z) / s, 0, int8.ACT_MAX) * s
        raise ValueError("no layers")


def _loss(q: torch.Tensor, t: torch.Tensor, cfg: FineTuneSettings) -> torch.Tensor:
    """Squared Q error plus a hinge keeping the teacher's greedy action ahead of every other action by
    ``margin`` x the teacher's own lead (the argmax is what flies; the margin is what survives rounding)."""
    a = t.argmax(-1, keepdim=True)
    lead = cfg.margin * (t.gather(-1, a) - t)
    rank = torch.relu(lead - (q.gather(-1, a) - q)).sum(-1).mean()
    return ((q - t) ** 2).mean() + cfg.rank_weight * rank


def device_input(obs: np.ndarray, grid: Grid) -> torch.Tensor:
    """The first layer's input as the device sees it: int16 of obs x inv_in_scale, dequantised."""
    return torch.tensor(int8.quantise_input(obs, grid.inv_in_scale) / float(grid.inv_in_scale), dtype=torch.float32)


def _flips(net: GridNet, x: torch.Tensor, greedy: np.ndarray) -> int:
    with torch.no_grad():
        return int((net(x).argmax(-1).numpy() != greedy).sum())


def fit(net: GridNet, obs: np.ndarray, q_t: np.ndarray, val: tuple, cfg: FineTuneSettings,
        gen: torch.Generator) -> dict:
    """One round of Adam on (obs, teacher Q), cosine learning rate; keeps the weights with the
    fewest teacher flips on the validation states (checked every ``cfg.every`` steps)."""
    x, y = device_input(obs, net.grid), torch.tensor(q_t, dtype=torch.float32)
    opt = torch.optim.Adam([{"params": list(net.v), "lr": cfg.lr}, {"params": list(net.b), "lr": cfg.lr_bias}])
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1 + math.cos(math.pi * k / cfg.steps)))
    best = (_flips(net, *val), 0, [p.detach().clone() for p in net.parameters()])
    for step in range(1, cfg.steps + 1):
        i = torch.randint(0, len(x), (min(cfg.batch, len(x)),), generator=gen)
        loss = _loss(net(x[i]), y[:, i], cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % cfg.every == 0 or step == cfg.steps:
            f = _flips(net, *val)
            if f <= best[0]:
                best = (f, step, [p.detach().clone() for p in net.parameters()])
    with torch.no_grad():
        for p, kept in zip(net.parameters(), best[2]):
            p.copy_(kept)
    return {"states": len(obs), "steps": cfg.steps, "last_loss": float(loss.detach()), "best_step": best[1],
            "validation_flips": best[0], "validation_pairs": int(val[1].size)}


def to_qnet(net: GridNet):
    """The recorded network: a trainer StackedQNet whose float32 weights are the dequantised integers."""
    from trainer.qnet import StackedQNet

    ints = net.int_weights()
    K, obs = ints[0].shape[0], ints[0].shape[1]
    q = StackedQNet(K, obs, tuple(w.shape[2] for w in ints[:-1]), ints[-1].shape[2])
    arrays = {}
    for i, (w, b) in enumerate(zip(ints, net.b)):
        s = np.stack([net.grid.weight_scales[d][i] for d in range(K)])[:, None, :]    # float64, as the device
        arrays[f"w{i}"] = (w.astype(np.float64) * s).astype(np.float32)
        arrays[f"b{i}"] = b.detach().numpy()[:, 0, :].astype(np.float32)
    q.load_numpy_weights(arrays)
    return q.eval()


#: seeds of the fine-tune's own states, apart from the export's (parity 0, calibration 1 000 003) and the
#: studies' held-out states (benchmarks/study_int8.py: 7, 2 000 006, 3 000 009)
TRAIN_SEED, VAL_SEED = 5_000_011, 6_000_001


def teacher_layers(teacher) -> dict[int, list]:
    w = teacher.numpy_weights()
    n = len(teacher.hidden) + 1
    return {d: [(w[f"w{i}"][d], w[f"b{i}"][d]) for i in range(n)] for d in range(teacher.n_drones)}


def _mixed_states(s: Scenario, n: int, rng: np.random.Generator, teacher, seed: int) -> np.ndarray:
    """3/4 from missions of random play, the planner and the teacher (per step and drone), 1/4 from
    export/targets/states.py's random/planner sampler with a quarter of the batteries redrawn (the shield's
    edge, where the parity gate also looks)."""
    from trainer.distill import visited_states

    from .targets.states import sample_world_states

    flown = visited_states(s, n - n // 4, rng, teacher, 0.5)
    return np.concatenate([flown, sample_world_states(s, max(1, n // 4), seed).obs(s)]).astype(np.float32)


def _teacher_q(teacher, obs: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return teacher(torch.from_numpy(np.ascontiguousarray(obs, np.float32))).numpy()


def _start(layers: dict[int, list], calib: np.ndarray, grid: Grid) -> tuple[list, list]:
    """GPTQ's integers and bias-corrected biases (in Q units) of every drone: where the fine-tune starts."""
    qs = {d: int8.quantise(layers[d], calib, grid.inv_in_scale) for d in sorted(layers)}
    ints, biases = [], []
    for i in range(len(layers[0])):
        ints.append(np.stack([qs[d][i].wq.T.astype(np.float32) for d in sorted(layers)]))
        s_in = [1.0 / grid.inv_in_scale if i == 0 else grid.act_scales[d][i - 1] for d in sorted(layers)]
        biases.append(np.stack([qs[d][i].b if qs[d][i].last else qs[d][i].bias * s_in[d] * grid.weight_scales[d][i]
                                for d in sorted(layers)]).astype(np.float32))
    return ints, biases


def fine_tune(s: Scenario, teacher, calib: np.ndarray, cfg: FineTuneSettings = FineTuneSettings(), log=None):
    """(recorded StackedQNet, Grid, record, the training states): the teacher fleet fine-tuned on its int8 grid."""
    cfg.check()
    t0 = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng([cfg.seed, TRAIN_SEED])
    teacher.eval()
    layers = teacher_layers(teacher)
    grid = make_grid(layers, calib)
    net = GridNet(*_start(layers, calib, grid), grid)
    val_obs = _mixed_states(s, cfg.val_states, np.random.default_rng([cfg.seed, VAL_SEED]), teacher, VAL_SEED + cfg.seed)
    val = (device_input(val_obs, grid), _teacher_q(teacher, val_obs).argmax(-1))
    data = [_mixed_states(s, cfg.states, rng, teacher, TRAIN_SEED + cfg.seed)]
    history = [{"round": "start (GPTQ)", "validation_flips": _flips(net, *val), "validation_pairs": int(val[1].size)}]
    for r in range(cfg.rounds + 1):
        obs = np.concatenate(data)
        history.append({"round": r, **fit(net, obs, _teacher_q(teacher, obs), val, cfg, gen)})
        if log:
            h = history[-1]
            log(f"fine-tune round {r}: {h['states']} states, validation flips {h['validation_flips']} / "
                f"{h['validation_pairs']} (start {history[0]['validation_flips']}), best step {h['best_step']}")
        if r < cfg.rounds:  # where the fine-tuned network itself flies
            data.append(visited_states_of(s, cfg.round_states, rng, to_qnet(net)))
    record = {"settings": asdict(cfg), "rounds": history, "method": "straight-through int8 weights (per-channel "
              "scales fixed), int16 fake-quantised activations, from GPTQ; loss: squared Q error + hinge on the "
              "teacher's greedy action", "seconds": round(time.perf_counter() - t0, 1)}
    return to_qnet(net), grid, record, np.concatenate(data)


def visited_states_of(s: Scenario, n: int, rng: np.random.Generator, actor) -> np.ndarray:
    from trainer.distill import visited_states

    return visited_states(s, n, rng, actor, 0.7)
