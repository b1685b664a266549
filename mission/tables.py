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


def markdown_header(headers: Sequence[str], align: str | None = None) -> str:
    """The header and alignment lines of a table, for one printed row by row as results arrive.

    ``align``: one letter per column, ``l`` / ``r`` / ``c`` (default: the first column left,
    the others right, as numbers are).
    """
    n = len(headers)
    align = align or ("l" + "r" * (n - 1))
    if len(align) != n or set(align) - set(_ALIGN):
        raise ValueError(f"align needs one of l/r/c per column ({n}), got {align!r}")
    return ("| " + " | ".join(cell_text(h) for h in headers) + " |\n"
            + "|" + "|".join(_ALIGN[a] for a in align) + "|")


def markdown_row(cells: Sequence, n_columns: int | None = None, digits: int | None = None) -> str:
    """One body line; ``n_columns`` (the header's length) is checked when given."""
    cells = list(cells)
    if n_columns is not None and len(cells) != n_columns:
        raise ValueError(f"a row has {len(cells)} cells, the table {n_columns} columns: {cells!r}")
    return "| " + " | ".join(cell_text(v, digits) for v in cells) + " |"


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence], align: str | None = None,
                   digits: int | None = None) -> str:
    """``headers`` and ``rows`` -> the table's lines joined by newlines (no trailing newline).

    ``align`` as :func:`markdown_header`; ``digits``: decimal places of every float cell.
    """
    lines = [markdown_header(headers, align)]
    lines += [markdown_row(row, len(headers), digits) for row in rows]
    return "\n".join(lines)
