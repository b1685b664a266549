"""Write an ArduPilot DataFlash (.bin) log with pymavlink's own record packer
(``DFReader.DFFormat`` + ``DFMessage.get_msgbuf``, what mavlogdump uses to write .bin files):
a self-describing FMT record per message type, then the records. Only the fields modn's
calibration reads (ground/calibrate.py), with ArduPilot's names: BAT (EnrgTot, RemPct), XKF1
(C, VN, VE, PD), CAM, MSG.

``tlog_to_dataflash`` turns one vehicle's messages of a tlog into such a log: the same flight,
as the vehicle would have logged it.
"""
from __future__ import annotations

from pymavlink import mavutil
from pymavlink.DFReader import DFFormat, DFMessage

FMT_TYPE = 128
SPECS = {  # name: (type id, format, columns)
    "MSG": (129, "QZ", "TimeUS,Message"),
    "BAT": (130, "QfffB", "TimeUS,Volt,Curr,EnrgTot,RemPct"),
    "XKF1": (131, "QBfff", "TimeUS,C,VN,VE,PD"),
    "CAM": (132, "QH", "TimeUS,Img"),
}


class DataFlashWriter:
    def __init__(self, path) -> None:
        self.f = open(path, "wb")
        self.fmt_fmt = DFFormat(FMT_TYPE, "FMT", 89, "BBnNZ", "Type,Length,Name,Format,Columns")
        self.formats = {}
        self._write(self.fmt_fmt, [FMT_TYPE, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns"])
        for name, (tid, fmt, cols) in SPECS.items():
            df = DFFormat(tid, name, 0, fmt, cols)
            import struct
            df.len = 3 + struct.calcsize(df.msg_struct)
            self.formats[name] = df
            self._write(self.fmt_fmt, [tid, df.len, name.encode(), fmt.encode(), cols.encode()])

    def _write(self, fmt: DFFormat, values) -> None:
        buf = DFMessage(fmt, list(values), False, None).get_msgbuf()
        if buf is None:
            raise ValueError(f"cannot pack {fmt.name} {values!r}")
        self.f.write(buf)

    def write(self, name: str, **fields) -> None:
        df = self.formats[name]
        self._write(df, [fields[c] for c in df.columns])

    def close(self) -> None:
        self.f.close()


def tlog_to_dataflash(tlog, out, sysid: int) -> None:
    """Vehicle ``sysid``'s battery, position and capture messages of ``tlog`` as a DataFlash log."""
    conn = mavutil.mavlink_connection(str(tlog))
    w = DataFlashWriter(out)
    w.write("MSG", TimeUS=0, Message=b"ArduCopter V4.5.7 (simulated)")
    images = 0
    while True:
        m = conn.recv_match(blocking=False)
        if m is None:
            break
        if m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
            continue
        us = int(round(m._timestamp * 1e6))
        kind = m.get_type()
        if kind == "BATTERY_STATUS":
            w.write("BAT", TimeUS=us, Volt=m.voltages[0] * 4 / 1000.0, Curr=m.current_battery / 100.0,
                    EnrgTot=m.energy_consumed * 100.0 / 3600.0, RemPct=m.battery_remaining)
        elif kind == "LOCAL_POSITION_NED":
            w.write("XKF1", TimeUS=us, C=0, VN=m.vx, VE=m.vy, PD=m.z)
        elif kind == "CAMERA_CAPTURE_STATUS" and m.image_status:
            images += 1
            w.write("CAM", TimeUS=us, Img=images)
    w.close()
