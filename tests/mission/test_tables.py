"""The one text-table renderer (mission/tables.py): what every command and benchmark prints."""
import pytest

from mission.tables import markdown_header, markdown_row, markdown_table


def test_alignment_escaping_and_missing_cells():
    text = markdown_table(["policy", "success", "steps"], [["a|b", 1.0, None], ["planner", 0.98765, 7]], digits=3)
    assert text.splitlines() == ["| policy | success | steps |", "|---|---:|---:|",
                                 "| a\\|b | 1.000 | — |", "| planner | 0.988 | 7 |"]


def test_explicit_alignment_and_non_finite_floats_are_kept_as_text():
    text = markdown_table(["x", "y"], [[float("nan"), "t"]], align="cl", digits=1)
    assert text.splitlines()[1:] == ["|:---:|---|", "| nan | t |"]


@pytest.mark.parametrize("rows, align", [([[1]], None), ([[1, 2]], "lx"), ([[1, 2]], "l")])
def test_a_row_or_alignment_that_does_not_fit_the_header_is_a_bug_in_the_caller(rows, align):
    with pytest.raises(ValueError):
        markdown_table(["a", "b"], rows, align=align)


def test_a_table_printed_row_by_row_is_the_same_table():
    headers, rows = ["run", "steps", "x planner"], [["seed 0", 7.738, "1.003"], ["seed 1", 7.768, "1.007"]]
    streamed = [markdown_header(headers, align="lrl")] + [markdown_row(r, len(headers), digits=2) for r in rows]
    assert "\n".join(streamed) == markdown_table(headers, rows, align="lrl", digits=2)
    with pytest.raises(ValueError):
        markdown_row([1, 2], n_columns=3)
