"""What a measurement ran on, measured at run time (docs/report.md, "Machine facts").

Nothing here is assumed about the host: the CPU model and core counts come from
/proc/cpuinfo and os, memory from /proc/meminfo, library versions from the installed
distributions (read without importing torch or onnxruntime). ``CpuWatch`` brackets a
measurement and reports the load average before and after and how much CPU *other*
processes used meanwhile: the machine's busy time from /proc/stat minus this process's
own CPU time (its children's included). Where a source does not exist (not Linux), the
field is None and ``unavailable`` says which source was missing: an absent fact is
reported as absent, never filled in.
"""
from __future__ import annotations

import os
import platform
import time
from importlib import metadata

#: the libraries whose versions change a latency (the runtimes bench times, and what they stand on)
LIBRARIES = ("numpy", "onnxruntime", "onnx", "torch", "pymavlink", "matplotlib")


def _read(path: str) -> str | None:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError:
        return None


def cpu_model(cpuinfo: str | None = None) -> str | None:
    """The first 'model name' in /proc/cpuinfo (x86), else 'Hardware'/'Model' (some ARM kernels)."""
    text = _read("/proc/cpuinfo") if cpuinfo is None else cpuinfo
    if not text:
        return platform.processor() or None
    found: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        key = key.strip().lower()
        if sep and value.strip() and key in ("model name", "hardware", "model", "cpu model") and key not in found:
            found[key] = value.strip()
    for key in ("model name", "cpu model", "hardware", "model"):
        if key in found:
            return found[key]
    return platform.processor() or None


def meminfo_mb(meminfo: str | None = None) -> dict:
    """MemTotal and MemAvailable of /proc/meminfo in MiB (None where absent)."""
    text = _read("/proc/meminfo") if meminfo is None else meminfo
    out = {"memory_total_mb": None, "memory_available_mb": None}
    for line in (text or "").splitlines():
        key, _, value = line.partition(":")
        parts = value.split()
        if not parts:
            continue
        if key == "MemTotal":
            out["memory_total_mb"] = round(int(parts[0]) / 1024, 1)
        elif key == "MemAvailable":
            out["memory_available_mb"] = round(int(parts[0]) / 1024, 1)
    return out


def library_versions(names=LIBRARIES) -> dict:
    """Installed version of each library, None if not installed (read from its metadata)."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def usable_cores() -> int | None:
    """Cores this process may run on (the affinity mask, e.g. a container's cpuset)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count()


def machine_facts() -> dict:
    """The host as it is now: CPU, cores, memory, OS, Python, library versions, load average."""
    unavailable = [p for p in ("/proc/cpuinfo", "/proc/meminfo", "/proc/stat") if _read(p) is None]
    return {
        "cpu": cpu_model(), "cores": os.cpu_count(), "cores_usable": usable_cores(),
        **meminfo_mb(),
        "os": platform.platform(), "arch": platform.machine(), "python": platform.python_version(),
        "libraries": library_versions(), "loadavg": _loadavg(),
        "unavailable": unavailable,
    }


def _proc_stat_jiffies(stat: str | None = None) -> tuple[int, int] | None:
    """(busy, total) clock ticks of the aggregate 'cpu' line of /proc/stat; busy excludes
    idle and iowait. Guest time is already inside user/nice, so it is not added twice."""
    text = _read("/proc/stat") if stat is None else stat
    if not text:
        return None
    for line in text.splitlines():
        if line.startswith("cpu "):
            v = [int(x) for x in line.split()[1:]]
            v += [0] * (8 - len(v))
            user, nice, system, idle, iowait, irq, softirq, steal = v[:8]
            busy = user + nice + system + irq + softirq + steal
            return busy, busy + idle + iowait
    return None


def _own_cpu_s() -> float:
    t = os.times()  # children: only those already waited for, which is how bench runs its cold starts
    return t.user + t.system + t.children_user + t.children_system


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


class CpuWatch:
    """``with CpuWatch() as w: measure()`` then ``w.result()``: what the machine did meanwhile."""

    def __enter__(self) -> "CpuWatch":
        self._load0 = _loadavg()
        self._stat0 = _proc_stat_jiffies()
        self._own0 = _own_cpu_s()
        self._t0 = time.monotonic()
        return self

    def __exit__(self, *exc) -> None:
        self._t1 = time.monotonic()
        self._own1 = _own_cpu_s()
        self._stat1 = _proc_stat_jiffies()
        self._load1 = _loadavg()

    def result(self) -> dict:
        wall = self._t1 - self._t0
        own = self._own1 - self._own0
        cores = os.cpu_count() or 1  # /proc/stat's aggregate line sums every CPU the kernel shows
        out = {"wall_s": round(wall, 3), "own_cpu_s": round(own, 3), "loadavg_before": self._load0,
               "loadavg_after": self._load1, "machine_busy_cpu_s": None, "other_cpu_s": None,
               "other_share_of_cores_pct": None}
        if self._stat0 is not None and self._stat1 is not None:
            tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
            busy = (self._stat1[0] - self._stat0[0]) / tick
            other = max(0.0, busy - own)  # ticks are coarse (10 ms): a small negative is rounding
            out.update(machine_busy_cpu_s=round(busy, 3), other_cpu_s=round(other, 3),
                       other_share_of_cores_pct=round(100.0 * other / (wall * cores), 1) if wall > 0 else None)
        return out


def describe(facts: dict, during: dict | None = None) -> str:
    """One line for a report's header, every word of it from the measurements above."""
    mem = facts.get("memory_total_mb")
    parts = [facts.get("cpu") or "CPU model unknown",
             f"{facts.get('cores')} cores ({facts.get('cores_usable')} usable)",
             f"{mem / 1024:.1f} GiB memory" if mem else "memory unknown"]
    if during:
        lb, la = during.get("loadavg_before"), during.get("loadavg_after")
        if lb and la:
            parts.append(f"load average {lb[0]:.2f} before, {la[0]:.2f} after")
        if during.get("other_cpu_s") is not None:
            parts.append(f"other processes used {during['other_cpu_s']:.1f} CPU-s "
                         f"({during['other_share_of_cores_pct']:.0f} % of all cores) during the "
                         f"{during['wall_s']:.0f} s measurement, this process {during['own_cpu_s']:.1f} CPU-s")
        else:
            parts.append("other processes' CPU use not measurable here (no /proc/stat)")
    return "; ".join(parts)
