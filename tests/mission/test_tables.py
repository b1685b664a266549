"""The one text-table renderer (mission/tables.py): what every command and benchmark prints."""
import pytest

from mission.tables import markdown_table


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
