"""Decision log: one JSON object per line, flushed as it is written (a crash loses nothing
already decided), plus a summary line at exit. The signing key never reaches it."""
from __future__ import annotations

import json
import math
import sys
from typing import IO, Any


def _clean(v: Any) -> Any:
    """JSON has no NaN or infinity: write them as null, so every line stays parseable."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


class DecisionLog:
    def __init__(self, path: str | None):
        self.path = path
        self._f: IO[str] | None = open(path, "a", encoding="utf-8") if path else None
        self.lines = 0

    def write(self, record: dict[str, Any]) -> None:
        if self._f is None:
            return
        self._f.write(json.dumps(_clean(record), separators=(",", ":")) + "\n")
        self._f.flush()
        self.lines += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def print_json(record: dict[str, Any], stream: IO[str] | None = None) -> None:
    stream = sys.stdout if stream is None else stream  # looked up now: a caller may have replaced it
    stream.write(json.dumps(_clean(record)) + "\n")
    stream.flush()
