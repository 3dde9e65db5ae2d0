"""segen.aot: the ahead-of-time twins of the run's kernels.

The twins are built once for this module into a temporary folder (about 10 s with
numba's cache warm) and checked against the just-in-time compiled functions they are
built from: the same run gives the same numbers to the last bit, a process that uses
them never sets numba up, and every way of not having them falls back to the JIT
functions.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from segen import aot, aot_build
from segen.parameters import paper_parameters
from segen.simulation import run_summary, simulate


@pytest.fixture(scope="module")
def twin_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("aot")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEGEN_AOT_DIR", str(folder))
        mp.delenv("SEGEN_AOT", raising=False)
        path = aot_build.build()
        assert path.parent == folder and path.exists()
    aot.forget()
    return folder


@pytest.fixture
def with_twins(twin_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("SEGEN_AOT_DIR", str(twin_dir))
    monkeypatch.delenv("SEGEN_AOT", raising=False)
    aot.forget()
    yield twin_dir
    aot.forget()


def _runs() -> list[tuple[dict, object]]:
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for changes in ({}, {"pressure": "lithostatic"}, {"segregation_velocity": "constant",
                                                          "diffusivity": "constant"}):
            prm = paper_parameters(0.5, 2.0, **changes)
            out.append((run_summary(prm, n_cells=60, rtol=1e-6),
                        simulate(prm, n_cells=60, rtol=1e-6)))
    return out


def test_twins_give_the_jit_results_to_the_last_bit(with_twins: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    assert aot.twins() is not None
    with_aot = _runs()
    monkeypatch.setenv("SEGEN_AOT", "0")
    assert aot.twins() is None
    jit = _runs()
    for (s_a, ds_a), (s_j, ds_j) in zip(with_aot, jit, strict=True):
        drop = {"wall_time_s"}
        assert {k: v for k, v in s_a.items() if k not in drop} == \
            {k: v for k, v in s_j.items() if k not in drop}
        for name in ds_j.data_vars:
            np.testing.assert_array_equal(ds_a[name].values, ds_j[name].values, err_msg=name)


def test_a_run_with_twins_never_sets_numba_up(with_twins: Path) -> None:
    code = ("import sys; from segen.cli import main; "
            "rc = main(['run', '--cells', '50', '-q', '--json']); "
            "print('SETUP', 'numba.np.arraymath' in sys.modules, 'scipy.linalg' in sys.modules)")
    env = {k: v for k, v in __import__("os").environ.items() if k != "SEGEN_AOT"}
    env["SEGEN_AOT_DIR"] = str(with_twins)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    assert "SETUP False False" in out.stdout, out.stdout + out.stderr
    assert "compiling" not in out.stderr  # built already: nothing to do


def test_other_argument_types_go_to_the_jit_function(with_twins: Path) -> None:
    from segen.bdf import _rms

    x, scale = np.arange(5.0), np.ones(5)
    assert aot.call(_rms, x, scale) == _rms(x, scale)
    xs = np.arange(5, dtype=np.float32)  # not the twin's float64: its conversion refuses
    assert aot.call(_rms, xs, scale.astype(np.float32)) == pytest.approx(_rms(x, scale))


def test_disabled_missing_and_failed_builds_fall_back(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setenv("SEGEN_AOT_DIR", str(tmp_path))
    monkeypatch.setenv("SEGEN_AOT", "0")
    assert aot_build.ensure_built() is None and aot.twins() is None
    monkeypatch.delenv("SEGEN_AOT")
    aot.forget()
    assert aot.twins() is None  # nothing built in this folder
    import numba.pycc

    def no_compiler(self: object) -> None:
        raise OSError("no C compiler")

    monkeypatch.setattr(numba.pycc.CC, "compile", no_compiler)
    assert aot_build.ensure_built() is None
    err = capsys.readouterr().err
    assert "ahead-of-time compilation failed" in err and "no C compiler" in err
    assert aot_build.ensure_built() is None  # remembered: not tried again for these sources
    assert capsys.readouterr().err == ""
    assert not list(tmp_path.glob("*.so")) and list(tmp_path.glob("*.failed"))
    aot.forget()


def test_builds_that_must_not_happen_are_skipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture) -> None:
    """No folder to write, sources saved since import, another build running: skipped,
    silently, with nothing written, and the run uses the JIT functions."""
    import fcntl

    monkeypatch.delenv("SEGEN_AOT", raising=False)
    monkeypatch.setenv("SEGEN_AOT_DIR", "/proc/segen-cannot-be-created")
    assert aot_build.ensure_built() is None
    with pytest.raises(aot_build.BuildSkipped, match="cannot create"):
        aot_build.build()
    monkeypatch.setenv("SEGEN_AOT_DIR", str(tmp_path))
    monkeypatch.setattr(aot, "source_key", lambda: "edited-since-import")
    with pytest.raises(aot_build.BuildSkipped, match="sources changed"):
        aot_build.build()
    monkeypatch.undo()
    monkeypatch.delenv("SEGEN_AOT", raising=False)
    monkeypatch.setenv("SEGEN_AOT_DIR", str(tmp_path))
    path = aot.module_path()
    assert path is not None
    with open(path.with_name(path.name.split(".")[0] + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # as a concurrent build holds it
        with pytest.raises(aot_build.BuildSkipped, match="another process"):
            aot_build.build()
        assert aot_build.ensure_built() is None
    assert capsys.readouterr().err.count("failed") == 0
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob("*.failed"))
    aot.forget()
