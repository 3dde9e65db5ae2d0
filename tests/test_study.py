"""Studies end to end: files, tables, figures, resumption after a kill, fits."""

import csv
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from matplotlib.image import imread

from segen.study import SUMMARY_COLUMNS, fit_power_law, load_study, paper_study_path, run_study

MINI = """
[study]
name = "mini"
kind = "paper"
cells = 24
check_cells = 48
[study.run]
rtol = 1e-6
steady_tol = 1e-7
[[grid]]
mu0 = [0.5, 0.8]
size_ratio = 2.5
"""


def test_mini_study_end_to_end(tmp_path):
    f = tmp_path / "mini.toml"
    f.write_text(MINI)
    study = load_study(f)
    assert len(study.runs) == 2 and len(study.check_runs) == 2
    out = tmp_path / "out"
    run_study(study, out, jobs=2)
    assert len(list((out / "runs").glob("*.nc"))) == 4
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and tuple(rows[0]) == SUMMARY_COLUMNS
    assert {float(r["mu0"]) for r in rows} == {0.5, 0.8}
    report = (out / "report.md").read_text()
    assert "Resolution" in report and "Exact steady state" in report
    assert (out / "report.html").read_text().count("<img") >= 3
    pngs = sorted((out / "figures").glob("*.png"))
    assert {p.stem for p in pngs} >= {"fig1_space_time", "fig2_energetics", "fig3_scaling"}
    for p in pngs:
        img = imread(p)
        assert img.shape[0] > 100 and img.std() > 0.01
        assert p.with_suffix(".pdf").stat().st_size > 1000
    # a second run recomputes nothing
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.nc")}
    run_study(study, out, jobs=2)
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.nc")} == stamps


def test_changed_options_are_recomputed_and_failures_reported(tmp_path, monkeypatch):
    import segen.simulation as simulation
    from segen.solver import SolverError
    from segen.study import StudyError

    f = tmp_path / "s.toml"
    f.write_text(MINI.replace("check_cells = 48\n", ""))
    out = tmp_path / "out"
    run_study(load_study(f), out, jobs=1)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.nc")}
    # another tolerance: the finished files do not answer the new question
    f.write_text(MINI.replace("check_cells = 48\n", "").replace("rtol = 1e-6", "rtol = 1e-7"))
    real = simulation.simulate

    def flaky(prm, **kw):
        if prm.cell.mu0 == 0.8:
            raise SolverError("BDF failed at t = 3 (step size too small); try Radau", 3.0, "x")
        return real(prm, **kw)

    monkeypatch.setattr(simulation, "simulate", flaky)
    with pytest.raises(StudyError, match="1 run"):
        run_study(load_study(f), out, jobs=1)
    after = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.nc")}
    done = [n for n in after if n.startswith("mu0=0.5")]
    assert done and after[done[0]] != stamps[done[0]]  # recomputed with the new rtol
    with open(out / "summary.csv") as fh:  # the failed run is listed, with why
        rows = list(csv.DictReader(fh))
    assert [r["mu0"] for r in rows] == ["0.5", "0.8"]
    assert rows[0]["status"] != "failed" and rows[0]["error"] == ""
    assert rows[1]["status"] == "failed" and "step size too small" in rows[1]["error"]
    assert rows[1]["E_gp"] == ""
    assert "mu0=0.8_size_ratio=2.5_N=24: SolverError" in (out / "report.md").read_text()


def test_solver_error_survives_a_process_boundary():
    import pickle

    from segen.solver import SolverError

    e = pickle.loads(pickle.dumps(SolverError("failed at t = 2", 2.0, "why")))
    assert str(e) == "failed at t = 2" and e.t_reached == 2.0 and e.reason == "why"


def test_killed_sweep_loses_and_recomputes_nothing(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(MINI.replace('kind = "paper"', 'kind = "generic"').replace(
        "mu0 = [0.5, 0.8]", "mu0 = [0.5, 0.65, 0.8]").replace("check_cells = 48\n", ""))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "segen.cli", "sweep", str(f), "-o", str(out), "--jobs", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    runs = out / "runs"
    deadline = time.time() + 240
    while time.time() < deadline and len(list(runs.glob("*.nc"))) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = {p: p.stat().st_mtime_ns for p in runs.glob("*.nc")}
    assert 1 <= len(finished) < 3, "kill the sweep while runs remain"
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    after = {p: p.stat().st_mtime_ns for p in runs.glob("*.nc")}
    assert len(after) == 3
    assert all(after[p] == t for p, t in finished.items())  # nothing recomputed
    assert not list(runs.glob(".*.tmp"))


def test_study_runs_on_a_local_dask_cluster(tmp_path):
    pytest.importorskip("dask.distributed")
    from segen.study import run_many

    f = tmp_path / "d.toml"
    f.write_text(MINI.replace("check_cells = 48\n", ""))
    study = load_study(f)
    rows = run_many(study.runs, tmp_path / "runs", dask="local")
    assert [r["mu0"] for r in rows] == [0.5, 0.8]
    assert len(list((tmp_path / "runs").glob("*.nc"))) == 2
    again = run_many(study.runs, tmp_path / "runs", dask="local")  # resumes: nothing to do
    assert [r["E_gp"] for r in again] == [r["E_gp"] for r in rows]


def test_power_law_fit_recovers_exponent_and_ci():
    rng = np.random.default_rng(0)
    x = np.logspace(-6, -3, 30)
    y = 2.0 * x**-0.5 * np.exp(rng.normal(0, 0.05, x.size))
    f = fit_power_law(x, y)
    assert f.exponent_ci[0] < -0.5 < f.exponent_ci[1]
    assert f.exponent_ci[1] - f.exponent_ci[0] < 0.05
    assert f.prefactor_ci[0] < 2.0 < f.prefactor_ci[1]
    exact = fit_power_law(x, 3 * x**0.25)
    assert exact.exponent == pytest.approx(0.25, abs=1e-12) and exact.r_squared == 1.0
    with pytest.raises(ValueError):
        fit_power_law([1, 2], [1, 2])


def test_paper_study_file_has_the_18_runs():
    s = load_study(paper_study_path())
    assert len(s.runs) == 18 and s.kind == "paper"
    keys = {(r.parameters.cell.mu0, r.parameters.material.size_ratio) for r in s.runs}
    from segen.parameters import PAPER_RUNS

    assert keys == set(PAPER_RUNS)
    assert len({r.slug for r in s.runs}) == 18


@pytest.mark.parametrize("text,word", [
    ("[study]\n", "grid"),
    ("[stud]\n", "stud"),
    ("[study]\nspeed = 1\n[[grid]]\nmu0 = 0.8\n", "speed"),
    ("[[grid]]\nwarp = [1]\n", "warp"),
    ("[[grid]]\nmu0 = [0.1]\n", "mu0"),
    ("[study]\ncells = 2.5\n[[grid]]\nmu0 = 0.8\n", "cells"),
    ("[study.run]\nfoo = 1\n[[grid]]\nmu0 = 0.8\n", "foo"),
    ("[study.run]\nrtol = 'x'\n[[grid]]\nmu0 = 0.8\n", "rtol"),
    ("[base]\ncell = 5\n[[grid]]\nmu0 = 0.8\n", "cell"),
])
def test_bad_study_files(tmp_path, text, word):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=word):
        load_study(f)
