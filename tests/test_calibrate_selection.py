"""segen.calibrate.selection: families across runs, leave one run out, the table.

The runs are made by segen itself with known constants at two size ratios, so the
truth is known: a joint fit of one run is that run's fit, the constants fitted to one
run predict the other (held out) to round-off when the family is the truth's, and the
truth's family has the lowest AIC on both.
"""

import importlib.util
import json
import shutil
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from segen.calibrate.fit import calibrate
from segen.calibrate.record import record_of_run
from segen.calibrate.selection import (
    RunData,
    dem_run_folders,
    dem_score,
    fit_joint,
    markdown,
    read_selection,
    score,
    select,
    write_selection,
)
from segen.cell.simulation import simulate
from segen.core.errors import InputError
from segen.laws.parameters import paper_parameters

ROOT = Path(__file__).resolve().parents[1]
DEM = ROOT / "validation" / "dem" / "r2_pw4.5_rough_i0.3"
TRUTH = {"cA": 0.2, "cB": 0.6}


def _run(size_ratio: float) -> RunData:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = simulate(paper_parameters(0.8, size_ratio, **TRUTH), n_cells=24, t_max=3000.0,
                      outputs_per_decade=8)
    rec = record_of_run(ds, f"R{size_ratio:g}")
    phi = np.vstack([rec.initial, rec.phi])
    return RunData(f"R{size_ratio:g}", rec, rec.z, phi, np.ones_like(phi),
                   float(rec.parameters.material.d_large))


@pytest.fixture(scope="module")
def runs():
    return [_run(2.0), _run(1.5)]


def test_a_joint_fit_of_one_run_is_that_runs_fit(runs):
    cal = calibrate(runs[0].record, "trewhela2021")
    values, rms, _ = fit_joint([runs[0].record], "trewhela2021")
    for c in TRUTH:
        assert values[c] == pytest.approx(cal.values[c], rel=1e-9)
    assert rms[0] == pytest.approx(cal.rms, rel=1e-6, abs=1e-12)


def test_the_truths_constants_fitted_on_one_run_predict_the_other(runs):
    values, rms, _ = fit_joint([runs[1].record], "trewhela2021")
    for c, v in TRUTH.items():
        assert values[c] == pytest.approx(v, rel=0.01)
    held = score(runs[0], "trewhela2021", values)
    assert held.rms < 1e-4 and rms[0] < 1e-4
    # a family the records were not made with does not predict the held-out run
    wrong, _, _ = fit_joint([runs[1].record], "constant+constant")
    assert score(runs[0], "constant+constant", wrong).rms > 10 * held.rms


def test_a_run_scored_at_its_own_constants_matches_its_own_numbers(runs):
    for run in runs:
        own, model = dem_score(run), score(run, "trewhela2021", TRUTH)
        assert model.rms < 1e-5 and model.rms_layer < 1e-5
        assert model.M == pytest.approx(own.M, abs=1e-5)
        assert model.segregation_strain == pytest.approx(own.segregation_strain, rel=1e-4)


def test_the_table_finds_the_truths_family_best_and_is_written(runs, tmp_path):
    sel = select(runs, ["trewhela2021", "constant+constant"])
    assert sel.best == {"R2": "trewhela2021", "R1.5": "trewhela2021"}
    for r in sel.runs:
        row = sel.row("trewhela2021", r)
        assert row["held_out_rms_phi"] < 1e-4 and row["rms_phi"] < 1e-4
        assert row["segregation_time_ratio"] == pytest.approx(1.0, rel=1e-4)
        assert sel.row("constant+constant", r)["held_out_rms_phi"] > 1e-3
    files = write_selection(sel, runs, tmp_path)
    assert all(f.exists() for f in files)
    doc = json.loads((tmp_path / "table.json").read_text())
    assert doc["best_by_aic"] == sel.best and len(doc["rows"]) == 4
    text = (tmp_path / "table.md").read_text()
    assert "## R2" in text and "## R1.5" in text and "phi_R2.png" in text
    header = (tmp_path / "table.csv").read_text().splitlines()[0]
    assert header.startswith("family,run,") and "held_out_rms_phi" in header
    # the table read back renders the same Markdown (the script's --from-table)
    assert markdown(read_selection(tmp_path / "table.json")) == text


def test_steady_runs_are_also_held_out_among_themselves(runs):
    # two steady runs and a third, not steady, of another size ratio made with other
    # constants: among the steady ones the truth predicts the held-out run exactly
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = simulate(paper_parameters(0.8, 2.5, cA=0.1, cB=0.3), n_cells=24,
                      t_max=3000.0, outputs_per_decade=8)
    rec = record_of_run(ds, "other")
    phi = np.vstack([rec.initial, rec.phi])
    other = RunData("other", rec, rec.z, phi, np.ones_like(phi),
                    float(rec.parameters.material.d_large), steady=False)
    three = [replace(r, steady=True) for r in runs] + [other]
    sel = select(three, ["trewhela2021"])
    assert sel.steady == ["R2", "R1.5"]
    for r in ("R2", "R1.5"):
        row = sel.row("trewhela2021", r)
        assert row["held_out_rms_phi_steady"] < 1e-4
        # with the other run in the pool, the joint constants are not the truth's
        assert row["held_out_rms_phi"] > 10 * row["held_out_rms_phi_steady"]
    assert "held_out_rms_phi_steady" not in sel.row("trewhela2021", "other")


def _script():
    spec = importlib.util.spec_from_file_location(
        "calibration", ROOT / "validation" / "dem" / "calibration.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _one_line(capsys, argv):
    assert _script().main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("calibration: error:") and "\n" not in err, err
    return err


def test_the_table_script_refuses_bad_input_with_one_line(tmp_path, capsys):
    out = str(tmp_path / "out")
    assert "no run folder" in _one_line(capsys, [str(tmp_path), "-o", out, "-q"])
    with pytest.raises(InputError, match="no such folder"):
        dem_run_folders(tmp_path / "nope")
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(DEM / "fields.nc", run / "fields.nc")
    assert "run.json" in _one_line(capsys, [str(tmp_path), "-o", out, "-q"])
    shutil.copy(DEM / "run.json", run / "run.json")
    assert "unknown closure family" in _one_line(
        capsys, [str(tmp_path), "-o", out, "-q", "--families", "trewhela2021,gajjar2014"])
    assert "every run folder is excluded (r*)" in _one_line(
        capsys, [str(tmp_path), "-o", out, "-q", "--exclude", "r*"])
    assert not (tmp_path / "out").exists()
