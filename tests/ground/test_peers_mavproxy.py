"""MAVProxy, the MAVLink world's command-line ground station, behind `modn fly --gcs`: it
detects every vehicle and every companion (component 191), and its own tlog holds the
companions' STATUSTEXT and NAMED_VALUE_FLOAT (docs/onboard.md, "What the operator sees").

MAVProxy installs without its GUI dependencies (`pip install --no-deps MAVProxy`, plus the
peers-mavlink extra), as the README's test command does."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("MAVProxy")
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from wire.address import free_udp_port  # noqa: E402


@pytest.mark.slow
def test_mavproxy_sees_the_vehicles_and_the_companions(tmp_path, low_battery_bundle):
    port = free_udp_port()
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    gcs = subprocess.Popen([sys.executable, str(mavproxy), "--master", f"udpin:127.0.0.1:{port}", "--daemon",
                            "--non-interactive", "--state-basedir", str(tmp_path)],
                           cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(2.0)  # MAVProxy binds its port
        fly = subprocess.run([sys.executable, "-m", "modn", "fly", "--bundle", str(low_battery_bundle), "--max-steps", "3",
                              "--speed", "20", "--logs", str(tmp_path / "logs"), "--gcs", f"udpout:127.0.0.1:{port}"],
                             capture_output=True, text=True, timeout=180)
        assert fly.returncode in (0, 1), fly.stderr[-2000:]
        time.sleep(1.0)
    finally:
        gcs.terminate()
        try:
            out, _ = gcs.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            gcs.kill()
            out, _ = gcs.communicate(timeout=5)
    for who in ("1:1", "2:1", "1:191", "2:191"):
        assert f"Detected vehicle {who}" in out, out[-3000:]
    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"), dialect="common")
    texts, values = [], []
    while (m := log.recv_match(type=["STATUSTEXT", "NAMED_VALUE_FLOAT"])) is not None:
        if m.get_srcComponent() == 191:
            (texts if m.get_type() == "STATUSTEXT" else values).append(m)
    assert any(t.text.startswith("c0: takeoff") for t in texts) and any(t.text.startswith("c1:") for t in texts)
    assert {v.name for v in values} == {"ACTION", "RESERVE"}
