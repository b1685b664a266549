"""`modn`: one command line for the whole flow. Each subcommand lives in its own module
under ``modn/commands`` and is imported only when it runs, so ``modn onboard`` never
loads torch.

Errors (docs/architecture.md, "Errors"): only ``mission.errors.InputError`` -- input the
user got wrong -- becomes ``modn: error: ...`` with exit status 2, like argparse's own
errors. Any other exception is a bug in modn and keeps its traceback (exit status 1)."""
from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> (module under modn.commands, one-line help)
COMMANDS = {
    "scenario": ("scenario", "show presets, fields and the derived numbers of a scenario"),
    "baseline": ("baseline", "random play or the simple planner on a scenario"),
    "train": ("train", "train one DQN per drone"),
    "evaluate": ("evaluate", "greedy evaluation of a training run"),
    "plot": ("plot", "plot training curves of runs"),
    "reproduce": ("reproduce", "run one of the paper's studies"),
    "sweep": ("sweep", "a grid over scenario fields or hyperparameters, like a study"),
    "figures": ("figures", "render a reproduced study's figures from its results.json"),
    "export": ("export", "export a training run to a self-describing bundle"),
    "distill": ("distill", "a small student network per drone from a bundle's, gated on mission quality"),
    "quantise": ("quantise", "fine-tune a bundle on the int8 grid: the device's network, gated on agreement and quality"),
    "bench": ("bench", "inference latency and energy against the battery budget"),
    "sitl": ("sitl", "run a simulated MAVLink fleet on loopback"),
    "onboard": ("onboard", "fly one drone's policy over MAVLink (companion computer)"),
    "fly": ("fly", "fleet + onboard agents on loopback: the whole mission on one machine"),
    "demo": ("demo", "the main job: train -> export -> fly on a small scenario"),
    "report": ("report", "one self-contained HTML page of a run, demo, bundle, benchmark or study folder"),
    "replay": ("replay", "rebuild a companion's decisions from its tlog and check them"),
    "calibrate": ("calibrate", "fit the energy model's power terms to a fleet's .tlog / DataFlash logs"),
    "plot-flight": ("plot_flight", "draw a flight's paths, batteries and task progress from its logs"),
    "keygen": ("keygen", "a new MAVLink 2 signing key file (32 random bytes, mode 0600)"),
}


class _OneLineParser(argparse.ArgumentParser):
    """An exit-2 error is one line naming what is wrong, not the whole usage above it
    (docs/reliability.md); `--help` still prints the usage."""

    def error(self, message: str):  # argparse's hook for its own errors
        fail(self.prog, message)


def fail(prog: str, message: str):
    print(f"{prog}: error: {' '.join(str(message).split())} (see `{prog} --help`)", file=sys.stderr)
    raise SystemExit(2)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """Only the subcommand being run is imported (its flags may need heavy modules: the
    trainer's need torch); the others appear in `modn --help` by name and one-line help."""
    parser = _OneLineParser(prog="modn", description="modn: train, export and fly energy-aware drone fleets.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        if name != wanted:
            sub.add_parser(name, help=help_text)
            continue
        mod = importlib.import_module(f"modn.commands.{module}")
        p = sub.add_parser(name, help=help_text, description=(mod.__doc__ or help_text).strip(),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _parser=p)
    return parser


def main(argv: list[str] | None = None) -> int:
    from mission.errors import InputError
    from modn.alloc import tune_malloc

    tune_malloc()
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        fail(args._parser.prog, str(exc))  # exits 2 with one line
    except KeyboardInterrupt:
        print("modn: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `modn ... | head`: the reader left; exit quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
