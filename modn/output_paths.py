"""Checks of the files and folders a command will write, made before it starts, so a bad
--report / --log / --tlog / --logs / --out is a one-line refusal (docs/architecture.md, "Errors")
and never a traceback minutes later, after the work is done."""
from __future__ import annotations

import tempfile
from pathlib import Path

from mission.errors import InputError


def check_output_file(path: str | None, flag: str) -> None:
    """``path`` can be created or appended to: not a folder, its folder creatable and writable."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{flag} {path}: is a folder, not a file")
    _check_folder(p.resolve().parent, flag, path)


def check_output_dir(path: str | None, flag: str) -> None:
    """``path`` is (or can be made) a folder we can write in."""
    if path is None:
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag} {path}: is a file, not a folder")
    _check_folder(p.resolve(), flag, path)


def _check_folder(folder: Path, flag: str, path: str) -> None:
    existing = folder
    while not existing.exists():  # the nearest folder that exists must let us create the rest
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{flag} {path}: {existing} is a file, not a folder")
    try:
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".modn-check-"):
            pass
    except OSError as exc:
        raise InputError(f"{flag} {path}: cannot write in {existing} ({exc.strerror})") from None
