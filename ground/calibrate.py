"""`modn calibrate`: the energy model's power terms fitted by least squares to what a fleet drew
(docs/energy.md, "Calibration").

Logs are read with pymavlink's readers (``mavutil.mavlink_connection``), which take both
telemetry logs (.tlog: `modn onboard --tlog`, `modn fly --logs`, MAVProxy, QGroundControl) and
ArduPilot DataFlash logs (.bin). From each vehicle it takes, with their time stamps:

* tlog: BATTERY_STATUS (energy_consumed, hJ; time_remaining x current x voltage for the energy
  left), LOCAL_POSITION_NED (velocity, altitude), CAMERA_CAPTURE_STATUS (image_status: the payload
  on), HEARTBEAT (the vehicle type);
* DataFlash: BAT (EnrgTot Wh, RemPct), XKF1 core 0 (VN, VE, PD), CAM (a capture: the payload was on
  around it), MSG (the firmware's name).

The fit: the pack's energy between two readings >= WINDOW_S apart, while airborne throughout, is
hover_w * (time hovering) + forward_w * (time moving) + payload_w * (time capturing); one row per
window, numpy's lstsq, standard errors from the residual variance. usable_wh: consumed + left
at each reading (tlog), or consumed / (1 - RemPct) (DataFlash), the median.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mission.calibration import Calibration
from mission.errors import InputError

#: shortest fit window (s): a few readings, so the 100 J resolution is a few percent of a window
WINDOW_S = 4.0
#: horizontal speed (m/s) above which a vehicle counts as in forward flight
MOVING_MPS = 0.5
#: altitude (m) above which a vehicle counts as airborne
AIRBORNE_M = 0.3
#: the fewest windows a fit takes (three terms and their uncertainties)
MIN_WINDOWS = 8
#: MAV_TYPE values of multicopters (the energy model's airframe)
MULTICOPTER_TYPES = {2, 3, 4, 13, 14, 15}
#: a DataFlash CAM record marks the payload on for this long after it (the capture status period)
CAM_HOLD_S = 0.25


@dataclass
class Series:
    """One vehicle's samples from one log."""

    energy: list = field(default_factory=list)    # (t, joules consumed)
    usable: list = field(default_factory=list)    # estimates of the usable energy, joules
    motion: list = field(default_factory=list)    # (t, horizontal speed, altitude)
    capture: list = field(default_factory=list)   # (t, 1 if the payload is on)


def _open(path: Path):
    from pymavlink import mavutil

    if not path.exists():
        raise InputError(f"log {path}: no such file")
    if path.stat().st_size == 0:
        raise InputError(f"log {path}: empty")
    try:
        return mavutil.mavlink_connection(str(path), robust_parsing=True) if path.suffix != ".bin" \
            else mavutil.mavlink_connection(str(path))
    except Exception as exc:  # pymavlink raises whatever its parser meets
        raise InputError(f"log {path}: not a telemetry or DataFlash log pymavlink can read ({exc})") from None


def read_log(path) -> dict:
    """System id (a tlog) or the file's name (a DataFlash log: one vehicle) -> its samples."""
    path = Path(path)
    conn = _open(path)
    try:
        return _read_bin(path, conn) if path.suffix == ".bin" else _read_tlog(path, conn)
    except InputError:
        raise
    except Exception as exc:  # a truncated file ends pymavlink's reader wherever it stops
        raise InputError(f"log {path}: cannot be read to the end ({type(exc).__name__}: {exc})") from None


def _read_tlog(path: Path, conn) -> dict[int, Series]:
    out: dict[int, Series] = {}
    types: set[int] = set()
    while True:
        m = conn.recv_match(blocking=False)
        if m is None:
            break
        kind = m.get_type()
        if kind == "BAD_DATA" or m.get_srcComponent() != 1:
            continue  # only the vehicles' own messages (component 1: the autopilot)
        t, sv = float(m._timestamp), out.setdefault(m.get_srcSystem(), Series())
        if kind == "HEARTBEAT":
            types.add(int(m.type))
        elif kind == "BATTERY_STATUS" and m.energy_consumed >= 0:
            sv.energy.append((t, m.energy_consumed * 100.0))
            volts = sum(v for v in m.voltages[:4] if v != 65535) / 1000.0
            if m.time_remaining > 0 and m.current_battery > 0:
                sv.usable.append(m.energy_consumed * 100.0 + m.time_remaining * m.current_battery / 100.0 * volts)
        elif kind == "LOCAL_POSITION_NED":
            sv.motion.append((t, math.hypot(m.vx, m.vy), -m.z))
        elif kind == "CAMERA_CAPTURE_STATUS":
            sv.capture.append((t, 1 if m.image_status else 0))
    if types and not types & MULTICOPTER_TYPES:
        raise InputError(f"log {path}: from another vehicle type (MAV_TYPE {sorted(types)}), not a multicopter")
    return {k: v for k, v in out.items() if v.energy or v.motion}


def _read_bin(path: Path, conn) -> dict[int, Series]:
    sv, firmware, cams = Series(), [], []
    while True:
        m = conn.recv_match(type=["BAT", "XKF1", "CAM", "MSG"])
        if m is None:
            break
        kind, t = m.get_type(), float(m._timestamp)
        if kind == "MSG":
            firmware.append(str(m.Message))
        elif kind == "BAT":
            sv.energy.append((t, float(m.EnrgTot) * 3600.0))
            if 0 < m.RemPct < 100:
                sv.usable.append(float(m.EnrgTot) * 3600.0 / (1.0 - m.RemPct / 100.0))
        elif kind == "XKF1" and getattr(m, "C", 0) == 0:
            sv.motion.append((t, math.hypot(m.VN, m.VE), -float(m.PD)))
        elif kind == "CAM":
            cams.append(t)
    if firmware and not any("copter" in f.lower() for f in firmware):
        raise InputError(f"log {path}: from another vehicle type ({firmware[0][:40]!r}), not ArduCopter")
    for t in cams:  # each capture: the payload on from it for CAM_HOLD_S (a later one extends it)
        sv.capture += [(t, 1), (t + CAM_HOLD_S, 0)]
    sv.capture.sort()
    return {str(path): sv} if sv.energy or sv.motion else {}  # one vehicle per DataFlash log


def _held(samples, a: float, b: float, pred) -> float:
    """Time in [a, b] during which ``pred(sample)`` holds, each sample holding until the next."""
    total = 0.0
    for (t, *v), nxt in zip(samples, samples[1:] + [(math.inf,)]):
        lo, hi = max(t, a), min(nxt[0], b)
        if hi > lo and pred(v):
            total += hi - lo
    return total


def windows(sv: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows [hover s, forward s, capture s], energy J, duration s of each airborne window."""
    rows, energy, spans = [], [], []
    e = sorted(sv.energy)
    i = 0
    for j in range(1, len(e)):
        a, b = e[i][0], e[j][0]
        if b - a < WINDOW_S:
            continue
        up = _held(sv.motion, a, b, lambda v: v[1] > AIRBORNE_M)
        if up >= (b - a) - 1e-6 and sv.motion and sv.motion[0][0] <= a:
            fwd = _held(sv.motion, a, b, lambda v: v[1] > AIRBORNE_M and v[0] > MOVING_MPS)
            cap = _held(sv.capture, a, b, lambda v: v[0] == 1)
            rows.append([up - fwd, fwd, cap])
            energy.append(e[j][1] - e[i][1])
            spans.append(b - a)
        i = j
    return np.array(rows, float).reshape(-1, 3), np.array(energy, float), np.array(spans, float)


def fit(series: list[Series], where: str) -> Calibration:
    parts = [windows(sv) for sv in series]
    x = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    span = np.concatenate([p[2] for p in parts])
    if not any(sv.energy for sv in series):
        raise InputError(f"{where}: no battery messages (BATTERY_STATUS energy_consumed, or DataFlash BAT)")
    if not any(sv.motion for sv in series):
        raise InputError(f"{where}: no position messages (LOCAL_POSITION_NED, or DataFlash XKF1)")
    if len(y) < MIN_WINDOWS or np.linalg.matrix_rank(x) < 3:
        missing = [n for n, c in zip(("hovering", "forward flight", "payload on"), (x > 0).any(axis=0)) if not c]
        raise InputError(f"{where}: too short to fit: {len(y)} airborne windows of >= {WINDOW_S:g} s "
                         f"(need {MIN_WINDOWS})" + (f", none with {', '.join(missing)}" if missing else ""))
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ coef
    dof = max(len(y) - 3, 1)
    cov = float(resid @ resid) / dof * np.linalg.inv(x.T @ x)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    usable = np.concatenate([np.asarray(sv.usable, float) for sv in series])
    if usable.size == 0:
        raise InputError(f"{where}: no reading of the energy left (BATTERY_STATUS time_remaining, or BAT RemPct)")
    mad = float(np.median(np.abs(usable - np.median(usable))))
    return Calibration(hover_w=float(coef[0]), forward_w=float(coef[1]), payload_w=float(coef[2]),
                       usable_wh=float(np.median(usable)) / 3600.0,
                       residual_p99_w=float(np.percentile(np.abs(resid / span), 99)), samples=int(len(y)),
                       hover_w_sd=float(sd[0]), forward_w_sd=float(sd[1]), payload_w_sd=float(sd[2]),
                       usable_wh_sd=1.4826 * mad / math.sqrt(usable.size) / 3600.0)


def calibrate(paths) -> Calibration:
    """Every vehicle of every log, one fit. A vehicle seen in several logs (a companion's tlog and
    the fleet's) counts once: the log with the most battery readings of it."""
    best: dict = {}
    for p in paths:
        got = read_log(p)
        if not got:
            raise InputError(f"log {p}: no battery or position messages from a vehicle")
        for sysid, sv in got.items():
            if sysid not in best or len(sv.energy) > len(best[sysid].energy):
                best[sysid] = sv
    where = str(paths[0]) if len(paths) == 1 else f"logs {', '.join(map(str, paths))}"
    return fit(list(best.values()), where).check(where)
