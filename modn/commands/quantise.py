"""A bundle whose policy is the network the int8 flight controller runs (docs/embedded.md,
"Quantisation-aware fine-tuning").

`modn quantise BUNDLE --out QBUNDLE` fine-tunes the teacher BUNDLE's networks with their
weights on the int8 grid (per-channel scales fixed, straight-through rounding, int16
activations fake-quantised as the device does) to keep the teacher's greedy actions on
visited states, and writes QBUNDLE, whose float32 weights are the dequantised integers: ONNX,
numpy, C and int8 then all run one network. Its manifest's `quantisation` section names the
teacher's weights sha256 and records the grid, the agreement of the device's integer
arithmetic with the recorded network on held-out states and the mission quality beside the
teacher's. Written only if the device agrees on >= 99.9 % of held-out (state, drone) pairs and
the recorded network and the device keep the teacher's success within 1 point and mean steps
within 1 % on held-out missions; otherwise one line with the numbers, exit 2, nothing written.
Then `modn export QBUNDLE --target c --quant int8` (gated at 99.9 % for such a bundle).
"""
from __future__ import annotations

import json
import sys

from mission.errors import InputError


def add_arguments(p) -> None:
    p.add_argument("bundle", metavar="BUNDLE", help="the teacher: a policy bundle (modn export)")
    p.add_argument("--out", required=True, metavar="QBUNDLE", help="bundle directory to create")
    p.add_argument("--force", action="store_true", help="replace QBUNDLE if it already holds a bundle")
    p.add_argument("--missions", type=int, default=500, help="held-out missions of the quality gate (default: 500)")
    p.add_argument("--steps", type=int, default=1500, help="Adam steps per round (default: 1500)")
    p.add_argument("--rounds", type=int, default=1,
                   help="rounds on the fine-tuned network's own states after the first (default: 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fine-tune's states and batches (default: 0)")
    p.add_argument("--json", action="store_true", help="print the manifest's quantisation section as JSON")


def run(args) -> int:
    from export.qat import FineTuneSettings
    from export.quantise import quantise_bundle

    if args.steps < 1 or args.rounds < 0 or args.seed < 0:
        raise InputError(f"--steps must be >= 1, --rounds and --seed >= 0; got {args.steps}, {args.rounds}, {args.seed}")
    cfg = FineTuneSettings(steps=args.steps, rounds=args.rounds, seed=args.seed)
    manifest = quantise_bundle(args.bundle, args.out, cfg, missions=args.missions, force=args.force,
                               log=lambda m: print(m, file=sys.stderr))
    q = manifest["quantisation"]
    print(json.dumps(q, indent=2) if args.json else f"bundle {args.out}: {q['summary']}")
    return 0
