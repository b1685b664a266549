"""The host as the tests read it, another way than bench/machine.py does: to check that what
a command says about the machine is what /proc and os say (docs/report.md, "Machine facts")."""
from __future__ import annotations

import os
import platform
import re
from pathlib import Path

import numpy as np
import pytest

#: the fixed sentence issue 17 removed ("shared machine: 2 cores, other engineers' jobs ..."), in pieces
OLD_CLAIMS = ("shared machine", "other engineers", "2 cores, other")


def _proc(path: str) -> str:
    try:
        return Path(path).read_text()
    except OSError:
        return ""


def assert_matches_this_host(m: dict) -> None:
    """The machine fields of any output against /proc/cpuinfo, /proc/meminfo and os."""
    assert m["cores"] == os.cpu_count()
    if hasattr(os, "sched_getaffinity"):
        assert m["cores_usable"] == len(os.sched_getaffinity(0))
    assert m["python"] == platform.python_version()
    assert m["libraries"]["numpy"] == np.__version__
    found = re.search(r"^model name\s*:\s*(.+)$", _proc("/proc/cpuinfo"), flags=re.M)
    if found:
        assert m["cpu"] == found.group(1).strip()
    total = re.search(r"^MemTotal:\s*(\d+) kB", _proc("/proc/meminfo"), flags=re.M)
    if total:
        assert m["memory_total_mb"] == pytest.approx(int(total.group(1)) / 1024, abs=0.1)
