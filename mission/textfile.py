"""The one reader of the text files a user hands us (scenario, mission, calibration, config
JSON): a file that cannot be read, is a folder, is too large or is not UTF-8 text is an
:class:`~mission.errors.InputError` of one line naming the file and what is wrong, never a
UnicodeDecodeError traceback (docs/reliability.md, "Refused input")."""
from __future__ import annotations

from pathlib import Path

from .errors import InputError

#: every file of ours a user edits is a few kB of JSON; anything far larger is not one
MAX_TEXT_BYTES = 16_000_000


def read_text_file(path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The text of ``path``; ``what`` names the kind of file in the message ("scenario file")."""
    try:
        with open(Path(path), "rb") as f:
            raw = f.read(max_bytes + 1)
    except IsADirectoryError:
        raise InputError(f"cannot read {what} {path}: it is a folder") from None
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(raw) > max_bytes:
        raise InputError(f"{what} {path}: larger than {max_bytes} bytes, not a {what}")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path}: not a text file (byte {exc.start} is not UTF-8)") from None
