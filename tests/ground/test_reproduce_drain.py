"""`modn reproduce drain --quick` (docs/energy.md, "The study"), in-process through the CLI: the
tightest batteries at K = 4 and 10, the exact model and a pack draining 2x, the nominal shield
beside the adaptive reserve. The adaptive one lets no pack fall; the nominal one does (so the
study can tell them apart); the table, the rows and the figure are written. Training flags and
bad values are refused before anything is flown or written."""
from __future__ import annotations

import json

import pytest

from modn.cli import main

pytestmark = pytest.mark.slow  # 8 flights on the manual clock, about 20 s


def test_the_quick_drain_study_writes_its_table_and_figure(tmp_path, capsys):
    import matplotlib.image

    out = tmp_path / "drain"
    assert main(["reproduce", "drain", "--quick", "--out", str(out), "--no-progress"]) == 0
    doc = json.loads((out / "results.json").read_text())
    rows = doc["rows"]
    assert len(rows) == 2 * 2 * 2 and {r["K"] for r in rows} == {4, 10}
    assert [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()] == rows
    adaptive = [r for r in rows if r["reserve"] == "adaptive"]
    assert all(r["violations"] == 0 and r["below_zero"] == 0 and r["home"] == r["K"] for r in adaptive)
    fell = [r for r in rows if r["reserve"] == "nominal" and r["drain"] == 2.0 and r["below_zero"] > 0]
    assert len(fell) == 2, "the nominal shield held at drain 2.0: the study no longer shows what it is for"
    exact = {(r["scenario"], r["reserve"]): (r["tasks_done"], r["steps"]) for r in rows if r["drain"] == 1.0}
    for name in ("paper-fixed", "grid-5"):  # exact model: the adaptive reserve costs nothing
        assert exact[(name, "adaptive")] == exact[(name, "nominal")]
    assert doc["totals"]["adaptive"]["below_zero"] == 0 and doc["totals"]["nominal"]["below_zero"] >= 2
    table = (out / "results.md").read_text()
    assert table.count("\n| paper-fixed | 4 | 102 |") == 2 and "| grid-5 | 10 | 110 | 2.0 |" in table
    image = matplotlib.image.imread(out / "drain.png")
    assert image.shape[0] > 400 and image.shape[1] > 600 and image.std() > 0.01  # drawn, not blank
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("argv, names", [
    (["--budget", "5"], "--budget"), (["--only", "x"], "--only"), (["--set", "battery=90"], "--set"),
    (["--seeds", "0"], "--seeds"), (["--workers", "2"], "--workers")])
def test_training_flags_and_bad_values_are_refused_before_flying(tmp_path, capsys, argv, names):
    out = tmp_path / "d"
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "drain", "--quick", "--out", str(out), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and names in err[0], err
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "drain", "--quick", "--out", str(f)])
    assert e.value.code == 2 and "--out" in capsys.readouterr().err
    assert f.read_text() == "x"
