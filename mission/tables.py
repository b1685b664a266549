"""The one text-table renderer: a Markdown (GitHub) table, as the commands print and the docs keep.

Every command, benchmark and report that prints a table calls :func:`markdown_table`, so the
format (alignment row, cell escaping, number formatting) is decided here once. It lives in
``mission/`` only because that package imports nothing of ours: every layer may use it.
"""
from __future__ import annotations

import math
from typing import Iterable, Sequence

#: column alignment -> the Markdown alignment row's cell
_ALIGN = {"l": "---", "r": "---:", "c": ":---:"}


def cell_text(value, digits: int | None = None) -> str:
    """One cell: None -> "—", floats rounded to ``digits`` places when given, "|" escaped."""
    if value is None:
        return "—"
    if isinstance(value, float) and digits is not None and math.isfinite(value):
        value = f"{value:.{digits}f}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence], align: str | None = None,
                   digits: int | None = None) -> str:
    """``headers`` and ``rows`` -> the table's lines joined by newlines (no trailing newline).

    ``align``: one letter per column, ``l`` / ``r`` / ``c`` (default: the first column left,
    the others right, as numbers are). ``digits``: decimal places of every float cell.
    """
    n = len(headers)
    align = align or ("l" + "r" * (n - 1))
    if len(align) != n or set(align) - set(_ALIGN):
        raise ValueError(f"align needs one of l/r/c per column ({n}), got {align!r}")
    lines = ["| " + " | ".join(cell_text(h) for h in headers) + " |",
             "|" + "|".join(_ALIGN[a] for a in align) + "|"]
    for row in rows:
        row = list(row)
        if len(row) != n:
            raise ValueError(f"a row has {len(row)} cells, the table {n} columns: {row!r}")
        lines.append("| " + " | ".join(cell_text(v, digits) for v in row) + " |")
    return "\n".join(lines)
