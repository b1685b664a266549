"""Name the flag in a refusal that comes from deeper down: the scenario, mission, fault and
profile parsers speak of what they read ("fault drop='250': ..."), the command line adds which
flag it came from, so every exit-2 line reads ``modn CMD: error: --flag: why``."""
from __future__ import annotations

import contextlib

from mission.errors import InputError


@contextlib.contextmanager
def for_flag(flag: str, when: str | None = None):
    """Re-raise an InputError raised inside as ``"{flag}: {message}"`` unless it already names
    the flag; ``when``: only messages that start with this text (the others pass unchanged)."""
    try:
        yield
    except InputError as exc:
        message = str(exc)
        if flag in message or (when is not None and not message.startswith(when)):
            raise
        bare = flag.lstrip("-").replace("-", "_") + ": "  # "faults: ..." -> "--faults: ..."
        raise InputError(f"{flag}: {message.removeprefix(bare)}") from None
