"""The policy on emulated Cortex-M boards: cross-compile, run in QEMU, check, measure.

For each board (mps2-an386 = Cortex-M4F, mps2-an500 = Cortex-M7 in qemu-system-arm) the
generated C target is linked with export/firmware/ (start-up, linker script, a semihosting
harness), run on parity states written to a file the firmware reads, and its answers read
back and compared with the host (docs/embedded.md):

* decisions: ``modn_decide`` on the board equals the onboard decision (float32; the
  shielded action of either side at a near-tie) or the host build of the same C (int8),
  and the Q-values agree with the host build's;
* flash = the load image (vector table + .text + .rodata + .data), RAM = .data + .bss +
  the worst stack, the larger of the static call graph (GCC -fcallgraph-info=su; each
  libgcc soft-float leaf routine charged LIBGCC_LEAF_STACK bytes) and the painted stack's
  high-water mark measured in the run;
* instructions per decision: QEMU -icount shift=0 advances the virtual clock 1 ns per
  guest instruction, the boards' SysTick counts that clock at 25 MHz, so one tick = 40
  instructions; the harness checks the scale on a loop of known length in every run.
  ``est_us`` = instructions / MHz, i.e. one cycle per instruction (CPI 1); ``est_us_cpi2``
  doubles it for the memory waits and 3-cycle FP multiply-adds of a real core.
"""
from __future__ import annotations

import ctypes
import re
import shutil
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from mission import Scenario
from mission.errors import InputError

MAGIC = 0x4E444F4D
CALIBRATION_LOOPS = 100_000
LIBGCC_LEAF_STACK = 32  # libgcc's soft-float routines push at most a few registers
CC = "arm-none-eabi-gcc"
QEMU = "qemu-system-arm"
CFLAGS = ["-mthumb", "-mfloat-abi=hard", "-std=c99", "-O2", "-Wall", "-Wextra", "-ffreestanding",
          "-ffunction-sections", "-fdata-sections", "-fstack-usage", "-fcallgraph-info=su"]


@dataclass(frozen=True)
class Board:
    target: str       # the name in `modn bench` JSON: mcu.<target>
    machine: str      # qemu-system-arm -M
    cpu_flags: tuple
    mhz: float        # the clock the estimate is quoted at
    mhz_source: str


BOARDS = (
    Board("cortex-m4", "mps2-an386", ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16"), 168.0,
          "STM32F405/F427 at 168 MHz, the Cortex-M4F of Pixhawk 1 / FMUv2-v3 flight controllers"),
    Board("cortex-m7", "mps2-an500", ("-mcpu=cortex-m7", "-mfpu=fpv5-d16"), 480.0,
          "STM32H743 at 480 MHz, the Cortex-M7 of Pixhawk 6 / FMUv6 flight controllers"),
)


def board(target: str) -> Board:
    for b in BOARDS:
        if b.target == target:
            return b
    raise InputError(f"unknown MCU target {target!r}; known: {', '.join(b.target for b in BOARDS)}")


def missing_tools() -> list[str]:
    """The cross-compiler and emulator this needs that are not on PATH (empty when all are)."""
    return [t for t in (CC, QEMU) if shutil.which(t) is None]


def require_tools() -> None:
    missing = missing_tools()
    if missing:
        raise InputError(f"{' and '.join(missing)} not found: the Cortex-M section needs Debian's gcc-arm-none-eabi, "
                         "libnewlib-arm-none-eabi and qemu-system-arm (apt-get install -y gcc-arm-none-eabi "
                         "libnewlib-arm-none-eabi qemu-system-arm)")


def _firmware_file(name: str) -> Path:
    return Path(str(resources.files("export").joinpath(f"firmware/{name}")))


def build_firmware(c_dir: Path, b: Board, work: Path, timeout_s: float = 600) -> Path:
    require_tools()
    work.mkdir(parents=True, exist_ok=True)
    elf = work / f"modn-{b.target}.elf"
    cmd = [CC, *b.cpu_flags, *CFLAGS, "-nostdlib", "-nostartfiles", "-T", str(_firmware_file("link.ld")),
           "-Wl,--gc-sections", "-I", str(c_dir), "-o", str(elf), str(_firmware_file("startup.c")),
           str(_firmware_file("main.c")), str(Path(c_dir) / "modn_policy.c"), "-lgcc"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=work, timeout=timeout_s)
    if p.returncode != 0:
        raise RuntimeError(f"cross-compiling for {b.target} failed:\n{p.stderr[-2000:]}")
    return elf


def section_sizes(elf: Path) -> dict[str, int]:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit() and \
                not parts[0].startswith((".debug", ".comment", ".ARM.attributes")):
            sizes[parts[0]] = int(parts[1])
    return sizes


def soft_double_routines(elf: Path) -> list[str]:
    """libgcc's software double-precision routines linked into the image (none when the code has no double)."""
    out = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    return sorted({line.split()[-1] for line in out.splitlines() if re.search(r"__aeabi_d|__.*df[23]", line)})


def static_stack(work: Path, root: str = "Reset_Handler") -> int:
    """Worst stack depth from ``root`` over the call graphs GCC wrote (*.ci)."""
    frame: dict[str, int] = {}
    edges: dict[str, set] = {}
    for ci in work.glob("*.ci"):
        text = ci.read_text()
        for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
            m = re.search(r"(\d+) bytes \((static|dynamic)", label)
            name = title.split(":")[-1] if ":" in title else title
            frame[name] = int(m.group(1)) if m else frame.get(name, LIBGCC_LEAF_STACK)
        for src, dst in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            edges.setdefault(src.split(":")[-1], set()).add(dst.split(":")[-1])
    if root not in frame:
        raise RuntimeError(f"no call graph for {root} in {work}")

    def depth(f: str, seen: frozenset) -> int:
        if f in seen:
            raise RuntimeError(f"recursion through {f}: no static stack bound")
        return frame.get(f, LIBGCC_LEAF_STACK) + max((depth(g, seen | {f}) for g in edges.get(f, ())), default=0)
    return depth(root, frozenset())


RECORD = np.dtype([("decide", "<i4"), ("decide_ticks", "<u4"), ("q_ticks", "<u4"), ("act_ticks", "<u4"),
                   ("q", "<f4", 10)])


def run_firmware(elf: Path, b: Board, state_bytes: list[bytes], work: Path, timeout_s: float = 300) -> dict:
    """Run the firmware on the states; returns its records, calibration and stack mark."""
    require_tools()
    size = len(state_bytes[0])
    (work / "modn_in.bin").write_bytes(struct.pack("<3I", MAGIC, len(state_bytes), size) + b"".join(state_bytes))
    out = work / "modn_out.bin"
    out.unlink(missing_ok=True)
    cmd = [QEMU, "-M", b.machine, "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", str(elf)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=work, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"{b.machine}: the firmware did not finish in {timeout_s:.0f} s") from None
    if p.returncode != 0 or not out.is_file():
        raise RuntimeError(f"{b.machine}: firmware failed (exit {p.returncode}): {(p.stdout + p.stderr).strip()[-500:]}")
    data = out.read_bytes()
    magic, n, calib = struct.unpack_from("<3I", data)
    if magic != MAGIC or len(data) != 12 + n * RECORD.itemsize + 4:
        raise RuntimeError(f"{b.machine}: malformed results ({len(data)} bytes for {n} records)")
    rec = np.frombuffer(data, RECORD, count=n, offset=12)
    (stack,) = struct.unpack_from("<I", data, 12 + n * RECORD.itemsize)
    return {"records": rec, "insns_per_tick": 2 * CALIBRATION_LOOPS / calib, "stack_high_water": stack,
            "semihosting_output": p.stdout.strip()}


def mcu_run(c_dir: Path, s: Scenario, drones: tuple[int, ...], states, b: Board, work: Path) -> dict:
    """Build for board ``b``, run on ``states`` (export.targets.states.WorldStates); sizes + records."""
    from export.targets.host_c import pack_state, state_type

    elf = build_firmware(c_dir, b, work)
    cls = state_type(s)
    blobs = [bytes(pack_state(cls, *states.one(i))) for i in range(len(states))]
    assert len(blobs[0]) == ctypes.sizeof(cls)
    run = run_firmware(elf, b, blobs, work)
    sec = section_sizes(elf)
    flash = sum(sec.get(k, 0) for k in (".isr_vector", ".text", ".rodata", ".ARM.exidx", ".data"))
    stack_static = static_stack(work)
    stack = max(stack_static, run["stack_high_water"])
    rec = run["records"].reshape(len(states), len(drones))
    insns = rec["decide_ticks"].astype(np.float64) * run["insns_per_tick"]
    q_insns = rec["q_ticks"].astype(np.float64) * run["insns_per_tick"]
    act_insns = rec["act_ticks"].astype(np.float64) * run["insns_per_tick"]
    return {
        "board": b.machine, "mhz": b.mhz, "mhz_source": b.mhz_source,
        "flash_bytes": int(flash), "ram_bytes": int(sec.get(".data", 0) + sec.get(".bss", 0) + stack),
        "sections": sec, "soft_double_routines": soft_double_routines(elf), "stack_static_bytes": int(stack_static), "stack_measured_bytes": int(run["stack_high_water"]),
        "instructions_per_decision": float(np.median(insns)),
        "instructions_per_decision_max": float(insns.max()),
        "instructions_network_only": float(np.median(q_insns)),
        "instructions_act": float(np.median(act_insns)),
        "insns_per_tick": run["insns_per_tick"],
        "est_us": float(np.median(insns)) / b.mhz, "est_us_cpi2": 2 * float(np.median(insns)) / b.mhz,
        "decide": rec["decide"].astype(np.int64), "q": rec["q"].astype(np.float32),
    }


def mcu_section(bundle: Path, quant: str = "float32", drone: int | None = 0, n_states: int = 300,
                targets=("cortex-m4", "cortex-m7"), seed: int = 0, int8_min_agreement: float | None = None) -> dict:
    """`modn bench`'s Cortex-M section: generate the C target from the bundle (with its host
    parity gate), run it on each board, and check the boards against the host."""
    from export.targets.build import export_target
    from export.targets.c_parity import run_c_policy
    from export.targets.host_c import CPolicy, compile_shared
    from export.targets.states import onboard_decisions, sample_world_states
    from onboard.runtime import load_bundle

    require_tools()
    rt = load_bundle(bundle)
    s = rt.scenario
    with tempfile.TemporaryDirectory(prefix="modn-mcu-") as tmp:
        tmp = Path(tmp)
        # the gate on at least 1000 states, as `modn export` does, however few the boards then run
        manifest = export_target(bundle, tmp / "t", "c", quant=quant, drone=drone, parity_states=max(n_states, 1000),
                                 seed=seed, int8_min_agreement=int8_min_agreement)
        info = manifest["targets"]["c"]
        drones = tuple(info["drones"])
        states = sample_world_states(s, n_states, seed + 17)  # fresh states, not the gate's own
        host = run_c_policy(CPolicy(compile_shared(tmp / "t", tmp / "host.so"), s), states, drones)
        _, executed, alternative = onboard_decisions(s, rt, states, drones, info["shield_margin"])
        out = {}
        for target in targets:
            b = board(target)
            r = mcu_run(tmp / "t", s, drones, states, b, tmp / target)
            dec, q = r.pop("decide"), r.pop("q")
            r["decide_equal_host_c"] = int((dec == host["decide"]).sum())
            r["decide_equal_onboard"] = int(((dec == executed) | (dec == alternative)).sum())
            r["max_abs_dq_vs_host_c"] = float(np.abs(q.astype(np.float64) - host["q"]).max())
            r["pairs"] = int(dec.size)
            r["passed"] = bool(r["decide_equal_host_c"] == dec.size and r["max_abs_dq_vs_host_c"] <= 1e-5 and
                               (quant == "int8" or r["decide_equal_onboard"] == dec.size))
            out[target] = r
    return {"quant": quant, "drones": list(drones), "int8_agreement": info["parity"]["argmax_agreement"],
            "kernel_host": info["parity"]["kernel"], "states": n_states, "weight_bytes": info["weight_bytes"],
            "float32_weight_bytes": info["float32_weight_bytes"], "targets": out}
