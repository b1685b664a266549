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


# ---------------------------------------------------------------- which calibration a run or bundle carries
#: the scenario name's mark of a calibrated model: ``<preset>+cal-<8 hex of the document's digest>``
TAG = "+cal-"
#: a calibrated training run keeps its calibration file here, so its exports can record it whole
RUN_FILE = "calibration.json"
_HEX = set("0123456789abcdef")


@dataclass(frozen=True)
class CalibrationFile:
    """A calibration as read from its file: the document, where it came from, and the sha256 of its bytes."""
    cal: Calibration
    path: Path
    file_sha256: str

    @property
    def tag(self) -> str:
        return self.cal.digest[:8]


def load(path) -> CalibrationFile:
    """:func:`read`, keeping the file's own hash (a bundle's manifest records both)."""
    from .textfile import read_text_file

    cal = read(path)
    text = read_text_file(Path(path), "calibration file")  # strict UTF-8: encoding it again gives the bytes read
    return CalibrationFile(cal, Path(path), hashlib.sha256(text.encode("utf-8")).hexdigest())


def tag_of(s) -> str | None:
    """The calibration a scenario (or a scenario name) carries, 8 hex digits; None: the preset's own model."""
    name = s if isinstance(s, str) else s.name
    _, sep, tag = name.rpartition(TAG)
    return tag if sep and len(tag) == 8 and set(tag) <= _HEX else None


def model_of(s) -> dict:
    """The energy model a scenario's shield trusts, in the calibration's terms (watts, Wh)."""
    w = s.unit_watts
    return {"hover_w": s.p_hover * w, "forward_w": s.p_forward * w, "payload_w": s.p_execute * w,
            "usable_wh": s.battery_wh}


def manifest_section(s, cf: CalibrationFile | None = None) -> dict | None:
    """A bundle manifest's ``calibration`` section: None for the preset's model; else the tag, the model the
    shield trusts (from the scenario) and, when the file is known, the fit and the hashes of document and file."""
    tag = tag_of(s)
    if tag is None:
        if cf is not None:
            raise ValueError(f"scenario {s.name!r} is not calibrated, yet a calibration file was given")
        return None
    if cf is not None and cf.tag != tag:
        raise InputError(f"calibration file {cf.path} (cal-{cf.tag}) is not the one scenario {s.name!r} carries")
    return {"id": tag, "model": model_of(s),
            "sha256": cf.cal.digest if cf else None,  # of the document (sorted JSON): reformatting keeps it
            "file": {"name": cf.path.name, "sha256": cf.file_sha256} if cf else None,
            "fit": cf.cal.to_dict() if cf else None}


def check_section(section, s, where: str) -> None:
    """A manifest's calibration section agrees with its scenario (tag and model), else the bundle was edited."""
    tag = tag_of(s)
    if section is None:
        return  # a bundle from before the section: its scenario's name still says which model it trusts
    ok = isinstance(section, dict) and section.get("id") == tag and isinstance(section.get("model"), dict)
    if ok:
        want = model_of(s)
        got = section["model"]
        ok = set(got) == set(want) and all(isinstance(got[k], (int, float)) and not isinstance(got[k], bool)
                                           and math.isclose(got[k], want[k], rel_tol=1e-9) for k in want)
    if not ok:
        raise InputError(f"{where}: its calibration section does not match its scenario {s.name!r} "
                         "(the manifest was edited); export the bundle again")


def for_run(s, cf: CalibrationFile | None, where: str):
    """The scenario a run is evaluated or exported with under ``--calibration``: a run on the preset's model
    takes the calibration; a calibrated run keeps its own and refuses any other (one run, one calibration)."""
    if cf is None:
        return s
    tag = tag_of(s)
    if tag is None:
        return apply(s, cf.cal)
    if tag == cf.tag:
        return s
    raise InputError(f"--calibration {cf.path} (cal-{cf.tag}) is not the calibration {where} was trained with "
                     f"(cal-{tag}); a run keeps the one it was trained with: drop --calibration")


def require_carried(section, s, cf: CalibrationFile, where: str) -> None:
    """``--calibration`` beside a bundle asks that the bundle's shield trusts exactly this calibration."""
    check_section(section, s, where)
    tag = tag_of(s)
    if tag is None:
        raise InputError(f"--calibration {cf.path}: {where} trusts its scenario's own energy model, not a "
                         f"calibration; export the run again with --calibration {cf.path}")
    full = section.get("sha256") if isinstance(section, dict) else None
    if (cf.cal.digest != full) if full else (cf.tag != tag):
        raise InputError(f"--calibration {cf.path} (cal-{cf.tag}) is not the calibration {where} trusts "
                         f"(cal-{tag}); use a bundle exported with it, or drop --calibration")


def stored_in(run_dir) -> CalibrationFile | None:
    """The calibration file a calibrated run kept (``RUN_FILE``), or None."""
    p = Path(run_dir) / RUN_FILE
    return load(p) if p.is_file() else None
