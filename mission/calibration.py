"""A calibration: the energy model's power terms fitted to what a fleet really drew
(`modn calibrate`, ground/calibrate.py; docs/energy.md), and how a scenario takes it.

The document (JSON): ``hover_w``, ``forward_w``, ``payload_w`` (watts), ``usable_wh`` (the pack's
usable energy), ``residual_p99_w`` (99th percentile of the fit's |residual| power), ``samples``
(fit windows), and each term's standard error ``<term>_sd``. :func:`apply` turns it into
scenario fields, so a bundle's manifest (and its hash) carries the calibrated model:

* hover: the paper's power model gives hover power from the airframe; the calibrated hover
  power is reached with the airframe mass that gives it (P_H ~ m^1.5), which also sets the
  size of one energy unit (``Scenario.joules_per_unit``);
* forward and payload: the rates P_F, P_E in those units (watts / ``unit_watts``);
* battery: the usable energy in those units;
* the scenario's name gets ``+cal-<8 hex of the document's hash>``.

numpy-free and import-free of the rest of mission/ but errors and the scenario it is given.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from .errors import InputError

#: a fit whose 99th-percentile residual exceeds this share of the hover power does not describe the fleet
MAX_RESIDUAL_SHARE = 0.25
TERMS = ("hover_w", "forward_w", "payload_w", "usable_wh")


@dataclass(frozen=True)
class Calibration:
    hover_w: float
    forward_w: float
    payload_w: float
    usable_wh: float
    residual_p99_w: float
    samples: int
    hover_w_sd: float = 0.0
    forward_w_sd: float = 0.0
    payload_w_sd: float = 0.0
    usable_wh_sd: float = 0.0

    def check(self, where: str = "calibration") -> "Calibration":
        """Refuse a calibration that cannot describe a multicopter: negative or zero power, a
        residual too large for the fit to mean anything."""
        for name in ("hover_w", "forward_w", "usable_wh"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{where}: {name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.payload_w) and self.payload_w >= 0):
            raise InputError(f"{where}: payload_w must be >= 0 (a payload draws power), got {self.payload_w!r}")
        if not (math.isfinite(self.residual_p99_w) and self.residual_p99_w >= 0):
            raise InputError(f"{where}: residual_p99_w must be >= 0, got {self.residual_p99_w!r}")
        if self.residual_p99_w > MAX_RESIDUAL_SHARE * self.hover_w:
            raise InputError(f"{where}: fit residual {self.residual_p99_w:.1f} W (p99) is over "
                             f"{MAX_RESIDUAL_SHARE:.0%} of the hover power {self.hover_w:.1f} W: the model does not fit")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 4:
            raise InputError(f"{where}: samples must be an integer >= 4, got {self.samples!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"

    @property
    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def from_dict(doc, where: str = "calibration") -> Calibration:
    if not isinstance(doc, dict):
        raise InputError(f"{where}: must be a JSON object with {', '.join(TERMS)}")
    known = {f.name for f in fields(Calibration)}
    missing = [n for n in ("hover_w", "forward_w", "payload_w", "usable_wh", "residual_p99_w", "samples")
               if n not in doc]
    if missing:
        raise InputError(f"{where}: missing {', '.join(missing)}")
    extra = sorted(set(doc) - known)
    if extra:
        raise InputError(f"{where}: unknown key(s) {', '.join(map(str, extra))}")
    for k, v in doc.items():
        if k != "samples" and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise InputError(f"{where}: {k} must be a number, got {v!r}")
    return Calibration(**{k: (int(v) if k == "samples" and isinstance(v, int) else v) for k, v in doc.items()}).check(where)


def read(path) -> Calibration:
    """A calibration file; refused like a bad scenario file (one line naming the file and why)."""
    from .textfile import read_text_file

    p = Path(path)
    text = read_text_file(p, "calibration file")  # a folder, a binary, a non-UTF-8 file: one line naming it
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"calibration file {p}: not JSON ({exc.msg} at line {exc.lineno})") from None
    return from_dict(doc, f"calibration file {p}")


def apply(s, cal: Calibration):
    """The scenario ``s`` with the calibrated power terms and battery (see the module docstring)."""
    from dataclasses import replace

    from .energy import hover_power_w

    model_hover = hover_power_w(s.airframe)
    mass = s.airframe.mass_kg * (cal.hover_w / model_hover) ** (2.0 / 3.0)
    try:
        t = s.replace(airframe=replace(s.airframe, mass_kg=mass))  # unit_watts now = cal.hover_w / p_hover
        unit_w = t.unit_watts
        return t.replace(name=f"{s.name}+cal-{cal.digest[:8]}", p_forward=cal.forward_w / unit_w,
                         p_execute=cal.payload_w / unit_w, battery=cal.usable_wh * 3600.0 / t.joules_per_unit)
    except InputError as exc:
        raise InputError(f"the calibration does not fit scenario {s.name!r}: {exc}") from None
