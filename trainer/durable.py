"""Writes that survive a power cut (docs/reliability.md, "What survives a crash").

A rename is atomic, but without fsync the kernel may put the new name on disk before the
data it points to: after a power cut the file exists and is empty or torn. So: write a
temporary file beside the target, fsync it, rename it over the target, then fsync the
folder so the rename itself is on disk.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable


def fsync_path(path: Path) -> None:
    """fsync one file or folder (a folder's fsync makes its entries' renames durable)."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if Path(path).is_dir() else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(folder: Path) -> None:
    """fsync every file under ``folder`` and every folder, deepest first."""
    folder = Path(folder)
    for root, dirs, files in os.walk(folder, topdown=False):
        for name in files:
            fsync_path(Path(root) / name)
        fsync_path(Path(root))


def durable_replace(tmp: Path, path: Path) -> None:
    """fsync ``tmp`` (a file or a whole folder), rename it to ``path``, fsync the parent."""
    tmp, path = Path(tmp), Path(path)
    if tmp.is_dir():
        fsync_tree(tmp)
    else:
        fsync_path(tmp)
    os.replace(tmp, path)
    fsync_path(path.parent)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` a temporary file beside ``path``, then :func:`durable_replace` it into
    place; on any failure the temporary is removed and ``path`` is untouched."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        durable_replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
