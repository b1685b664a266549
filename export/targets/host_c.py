"""The generated C built on this machine with ``cc``: the one place the host build lives.

A shared library called through ctypes (the export-time parity gate, tests, `modn bench`'s
host checks) and a program linked with a harness (bench/c_host.py's timing harness). The
state struct is mirrored field by field and checked against ``modn_state_bytes()`` so a
layout slip cannot pass.
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np

from mission import Scenario
from mission.encoder import obs_size
from mission.errors import InputError

from .c_gen import SOURCE

#: strict C99: the target must build with any conforming compiler, warnings are errors
CFLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O3"]
#: for timing on this machine as numpy's BLAS dispatches to it; C99 mode keeps GCC from contracting
#: into FMAs, so the sums are the ones the parity gate checked
TIMING_CFLAGS = ["-std=c99", "-O3", "-march=native"]


def find_cc() -> str:
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    raise InputError("no C compiler (cc, gcc or clang) on PATH: the C target's parity gate compiles the "
                     "generated code on this machine; install one (Debian: apt-get install -y gcc)")


def _cc(args: list[str], what: str, timeout_s: float) -> None:
    cmd = [find_cc(), *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if p.returncode != 0:
        raise RuntimeError(f"{what} does not compile ({' '.join(cmd)}):\n{p.stderr[-2000:]}")


def compile_shared(c_dir: Path, out: Path, timeout_s: float = 300) -> Path:
    """The generated C as a shared library (strict C99 flags)."""
    _cc([*CFLAGS, "-fPIC", "-shared", "-o", str(out), str(Path(c_dir) / SOURCE), "-I", str(c_dir)],
        "the generated C", timeout_s)
    return out


def compile_program(c_dir: Path, main_c: Path, out: Path, flags=TIMING_CFLAGS, timeout_s: float = 600) -> Path:
    """The generated C linked with the program ``main_c`` (e.g. a timing harness)."""
    _cc([*flags, "-I", str(c_dir), "-o", str(out), str(main_c), str(Path(c_dir) / SOURCE)],
        f"{Path(main_c).name} with the generated C", timeout_s)
    return out


def state_type(s: Scenario):
    K, Kt = s.n_drones, s.n_tasks

    class ModnState(ctypes.Structure):
        _fields_ = [("battery", ctypes.c_float * K), ("task_xy", ctypes.c_int32 * (2 * Kt)),
                    ("remaining", ctypes.c_int32 * Kt), ("drone_xy", ctypes.c_int32 * (2 * K)),
                    ("last_action", ctypes.c_int32 * K)]
    return ModnState


def pack_state(cls, task_xy, pos, last_action, remaining, battery):
    st = cls()
    st.battery[:] = [float(v) for v in battery]  # c_float: rounded to nearest float32, as the caller must
    st.task_xy[:] = [int(v) for v in np.ravel(task_xy)]
    st.remaining[:] = [int(v) for v in remaining]
    st.drone_xy[:] = [int(v) for v in np.ravel(pos)]
    st.last_action[:] = [int(v) for v in last_action]
    return st


class CPolicy:
    """ctypes view of a compiled modn_policy shared library."""

    def __init__(self, so: Path, s: Scenario):
        self.lib = ctypes.CDLL(str(so))
        self.s, self.n_obs = s, obs_size(s)
        self.State = state_type(s)
        fp = ctypes.POINTER(ctypes.c_float)
        sp = ctypes.POINTER(self.State)
        for name, args in (("modn_q", [ctypes.c_int, fp, fp]), ("modn_act", [ctypes.c_int, fp]),
                           ("modn_decide", [ctypes.c_int, sp]), ("modn_encode", [sp, fp]),
                           ("modn_shield", [ctypes.c_int, sp, ctypes.c_int]), ("modn_drone_loaded", [ctypes.c_int]),
                           ("modn_state_bytes", []), ("modn_kernel", [])):
            f = getattr(self.lib, name)
            f.argtypes, f.restype = args, {"modn_state_bytes": ctypes.c_uint, "modn_kernel": ctypes.c_char_p}.get(name, ctypes.c_int)
        if self.lib.modn_state_bytes() != ctypes.sizeof(self.State):
            raise RuntimeError(f"struct modn_state is {self.lib.modn_state_bytes()} bytes in C, "
                               f"{ctypes.sizeof(self.State)} in the ctypes mirror")

    def state(self, *encode_args):
        return pack_state(self.State, *encode_args)

    def _fptr(self, a: np.ndarray):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_float))

    def q(self, drone: int, obs: np.ndarray) -> np.ndarray | None:
        x = np.ascontiguousarray(obs, np.float32)
        q = np.zeros(10, np.float32)
        return q if self.lib.modn_q(drone, self._fptr(x), self._fptr(q)) == 0 else None

    def act(self, drone: int, obs: np.ndarray) -> int:
        return self.lib.modn_act(drone, self._fptr(np.ascontiguousarray(obs, np.float32)))

    def encode(self, st) -> np.ndarray | None:
        x = np.zeros(self.n_obs, np.float32)
        return x if self.lib.modn_encode(ctypes.byref(st), self._fptr(x)) == 0 else None

    def kernel(self) -> str:
        return self.lib.modn_kernel().decode()

    def decide(self, drone: int, st) -> int:
        return self.lib.modn_decide(drone, ctypes.byref(st) if st is not None else None)
