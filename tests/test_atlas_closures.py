"""validation/dem/atlas_closures.py: its input checks and the numbers of its summary.

The fits themselves are segen calibrate's (tests/test_calibrate.py recovers known
constants from a segen run); here the script refuses what it cannot use, with one line,
and its summary states the ranges and ratios of the rows it is given.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ATLAS_RUN = ROOT / "validation" / "dem" / "atlas_r2_i0.3"
KEYS = ("paper", "measured", "fit, paper mu(I)", "fit, measured mu(I)")


def _script():
    spec = importlib.util.spec_from_file_location(
        "atlas_closures", ROOT / "validation" / "dem" / "atlas_closures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _refused(capsys, argv):
    assert _script().main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("atlas_closures: ") and "\n" not in err, err
    return err


def test_bad_input_is_refused_with_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert "no such folder" in _refused(capsys, [str(tmp_path / "nope"), "-o", str(out)])
    assert "no atlas_* folder" in _refused(capsys, [str(tmp_path), "-o", str(out)])
    # an atlas folder without compare.json is not an atlas run yet
    run = tmp_path / "atlas_x"
    run.mkdir()
    for f in ("fields.nc", "run.json"):
        shutil.copy(ATLAS_RUN / f, run / f)
    assert "no atlas_* folder" in _refused(capsys, [str(tmp_path), "-o", str(out)])
    assert "--cells 2" in _refused(capsys, [str(tmp_path), "-o", str(out), "--cells", "2"])
    assert not out.exists()


def test_the_measured_closures_are_those_of_compare_json():
    closures, friction = _script()._measured(ATLAS_RUN)
    c = json.loads((ATLAS_RUN / "compare.json").read_text())["closures"]
    assert closures == {k: c[k]["value"] for k in ("cA", "cB", "cE")}
    assert friction == {"mu1": c["mu1"]["value"], "mu2": c["mu2"]["value"], "I0": c["I0"]}


def test_measured_closures_a_continuum_cannot_run_are_refused(tmp_path, capsys):
    run = tmp_path / "atlas_bad"
    run.mkdir()
    for f in ("fields.nc", "run.json"):
        shutil.copy(ATLAS_RUN / f, run / f)
    cmp = json.loads((ATLAS_RUN / "compare.json").read_text())
    cmp["closures"]["mu2"]["value"] = 0.5 * cmp["closures"]["mu1"]["value"]
    (run / "compare.json").write_text(json.dumps(cmp))
    err = _refused(capsys, [str(tmp_path), "-o", str(tmp_path / "out")])
    assert "atlas_bad: the measured closures of compare.json are not usable" in err


def _row(name, R, rms, measured, fitted, ratio):
    """A row of analyse(): rms and segregation-time ratio per set, constants."""
    scores = {k: {"cB": 1.0, "cA": 0.1, "rms": rms[i], "rms_layer": 0.2, "rms_wall": 0.3,
                  "M": 0.9, "segregation_strain": 100.0,
                  "segregation_time_dem_over_model": ratio[i]} for i, k in enumerate(KEYS)}
    fit = {c: {"value": fitted[c], "low": 0.9 * fitted[c], "high": 1.1 * fitted[c]}
           for c in ("cB", "cA")}
    return {"name": name, "size_ratio": R, "plate_inertial_number": 0.3,
            "measured": measured, "scores": scores,
            "fits": {"fit, paper mu(I)": fit, "fit, measured mu(I)": fit}}


def test_the_summary_states_the_ranges_and_ratios_of_its_rows():
    rows = [_row("a", 1.5, [0.10, 0.09, 0.06, 0.05], {"cA": 0.05, "cB": 0.5},
                 {"cA": 0.10, "cB": 0.55}, [1.5, 0.6, 1.0, 1.1]),
            _row("b", 2.0, [0.08, 0.12, 0.05, 0.04], {"cA": 0.04, "cB": 0.2},
                 {"cA": 0.12, "cB": 0.6}, [0.7, None, 0.9, 0.95])]
    text = _script().markdown(rows, 40)
    assert ("paper's closures 0.08-0.1, measured 0.09-0.12, fitted 0.05-0.06 (paper "
            "mu(I)) and 0.04-0.05 (measured mu(I))") in text
    # fitted over measured: cA 0.10/0.05 = 2 and 0.12/0.04 = 3; cB 1.1 and 3
    assert "cA 2-3 times, cB 1.1-3 times" in text
    # a missing ratio is left out of its range, not counted as zero
    assert "paper's 0.7-1.5, measured 0.6, fitted 0.95-1.1" in text
    assert "| a | 1.5 | 1 | 0.1 | 0.1 |" in text


def test_the_joint_fits_are_tabled_beside_each_runs_own_fit():
    rows = [_row("a", 1.5, [0.10, 0.09, 0.06, 0.05], {"cA": 0.05, "cB": 0.5},
                 {"cA": 0.10, "cB": 0.55}, [1.5, 0.6, 1.0, 1.1])]
    level = {"plate_inertial_number": 0.3, "fitted": ["cB", "cE", "cA"],
             "values": {"cB": 1.15, "cE": 1e-6, "cA": 0.11}, "n_solves": 300,
             "runs": {"a": {"rms": 0.07, "segregation_time_dem_over_model": 0.98}}}
    text = _script().markdown(rows, 40, [level])
    assert "## One set of constants for every size ratio of a shear level" in text
    # the run's own fit (measured mu(I)) is its fourth RMS, 0.05
    assert ("| 0.3 | cB, cE, cA | cB = 1.15, cE = 1e-06, cA = 0.11 | a | 0.07 | 0.98 | "
            "0.05 |") in text
    assert "One set of constants" not in _script().markdown(rows, 40)
