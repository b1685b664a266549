"""Optional TensorBoard logging of a training run, beside metrics.csv (docs/reproduction.md, "TensorBoard").

metrics.csv stays the record; this writes the same numbers as TensorBoard scalars to
RUN_DIR/tensorboard/, with the collected transitions as the global step, so that runs of any
wall-clock speed line up. `tensorboard --logdir RUN_DIR` (or a study's DIR/runs) shows them.
"""
from __future__ import annotations

from pathlib import Path

from mission.errors import InputError

#: metrics.csv columns shown as scalars (the rest are counters already on the x axis)
ROW_SCALARS = ("success_rate", "mean_steps", "mean_energy_left", "loss", "exploration")
VALIDATION_SCALARS = ("success_rate", "mean_steps", "mean_energy_used")


class _NoLog:
    def row(self, row: dict) -> None:
        pass

    def validation(self, ev: dict) -> None:
        pass

    def close(self) -> None:
        pass


class TensorBoardLog(_NoLog):
    def __init__(self, log_dir: Path):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # torch's writer needs the tensorboard package
            raise InputError("--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'") from None
        self.writer = SummaryWriter(log_dir=str(log_dir))

    def row(self, row: dict) -> None:
        step = int(row["env_steps"])
        for key in ROW_SCALARS:
            value = row.get(key)
            if value not in (None, ""):
                self.writer.add_scalar(f"train/{key}", float(value), step)

    def validation(self, ev: dict) -> None:
        for key in VALIDATION_SCALARS:
            self.writer.add_scalar(f"validation/{key}", float(ev[key]), int(ev["env_steps"]))

    def close(self) -> None:
        self.writer.close()


def open_log(run_dir: Path, enabled: bool):
    """A TensorBoard log under RUN_DIR/tensorboard, or a log that drops everything."""
    return TensorBoardLog(Path(run_dir) / "tensorboard") if enabled else _NoLog()
