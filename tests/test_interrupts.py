"""Stop signals in every verb, a closed stdout, and no child process outliving segen
(segen.core.signals, the figure processes of segen.study.plotting; docs/faults.md);
and what a study reports of its time and progress.

Each test runs a real ``segen`` process and checks its descendants by pid in /proc.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from segen.core.signals import STOP_GRACE
from test_faults import _alive, _children, _env, _temporaries, _wait_for, needs_proc

WAIT = 240.0  # a shared machine: generous limits for what must happen

# Three runs of a fraction of a second, and their resolution checks: the report then
# draws three figures (two scaling figures and the resolution figure) over two processes.
STUDY = """
[study]
name = "figs"
cells = 24
check_cells = 48
[study.run]
rtol = 1e-6
steady_tol = 1e-7
[[grid]]
mu0 = [0.5, 0.65, 0.8]
size_ratio = 2.5
"""


def _as_in_the_foreground() -> None:
    """SIGINT at its default in the child, as for a command run at a terminal.

    A shell starts a background command (``make test &``) with SIGINT ignored, an
    ignored signal stays ignored across fork and exec, and Python then installs no
    KeyboardInterrupt: the SIGINT the tests send would be ignored by the command when
    the suite itself runs with SIGINT ignored. (A ``preexec_fn`` in a process with
    threads, as a pytest-xdist worker, is safe here: it only sets a signal's
    disposition, taking no lock.)
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _segen(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "segen.cli", *args], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_as_in_the_foreground,
                            **kwargs)


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _maps(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return ""


def _complete(path: Path) -> bool:
    """A PNG ends with its IEND chunk, a PDF with %%EOF."""
    data = path.read_bytes()
    if path.suffix == ".png":
        return data[:8] == b"\x89PNG\r\n\x1a\n" and data[-12:-4] == b"\0\0\0\0IEND"
    if path.suffix == ".pdf":
        return data[:5] == b"%PDF-" and b"%%EOF" in data[-32:]
    return True


@pytest.fixture(scope="module")
def finished_study(tmp_path_factory):
    """A study whose runs are all finished (no report yet): a sweep of it goes straight
    to its figures."""
    d = tmp_path_factory.mktemp("figs")
    study = d / "figs.toml"
    study.write_text(STUDY)
    code = ("import sys; from segen.study.studies import load_study, run_study; "
            "run_study(load_study(sys.argv[1]), sys.argv[2], jobs=2)")
    subprocess.run([sys.executable, "-c", code, str(study), str(d / "out")], env=_env(),
                   check=True, timeout=WAIT, capture_output=True)
    return study, d / "out"


@needs_proc
@pytest.mark.parametrize("sig,status", [(signal.SIGKILL, -9), (signal.SIGTERM, 143),
                                        (signal.SIGHUP, 129)])
def test_killing_a_sweep_in_its_figure_phase_leaves_no_process_and_no_partial_figure(
        finished_study, sig, status):
    study, out = finished_study
    figures = out / "figures"
    # The figure phase lasts a second or two: a sweep that draws its figures faster than
    # this test sees its figure processes is not killed in that phase and tells
    # nothing, so it is tried again (at most five times), never counted as a pass.
    for _attempt in range(5):
        for f in figures.glob("*") if figures.exists() else []:
            f.unlink()  # every figure the kill leaves must be this sweep's, whole
        proc = _segen("sweep", str(study), "-o", str(out), "--jobs", "2")
        try:
            me = _cmdline(proc.pid)

            def drawing(proc=proc, me=me) -> list[int]:  # the forked figure processes:
                return [p for p in _children(proc.pid) if _cmdline(p) == me]  # same command

            _wait_for(lambda proc=proc: len(drawing()) >= 2 or proc.poll() is not None,
                      what="the figure processes")
            if proc.poll() is not None:
                proc.communicate(timeout=60)
                continue  # the sweep ended before its figures could be met
            kids = _children(proc.pid)
            os.kill(proc.pid, sig)
            _, err = proc.communicate(timeout=60)  # returns: no child holds stdout/stderr
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        break
    else:
        pytest.fail("in five sweeps the figure processes were never met before the end")
    assert proc.returncode == status, err
    _wait_for(lambda: not _alive(kids), timeout=10.0, what="the figure processes to exit")
    if sig != signal.SIGKILL:
        lines = err.strip().splitlines()
        assert lines[-1] == f"segen: interrupted by {signal.Signals(sig).name}", err
        assert "Traceback" not in err
    # every figure complete or absent, and no temporary file (after SIGKILL too: the
    # figure processes end by SIGTERM, which removes their temporaries)
    _wait_for(lambda: not _temporaries(figures) if figures.exists() else True, timeout=10.0,
              what="the temporary figure files to be removed")
    for f in figures.glob("*") if figures.exists() else []:
        assert _complete(f), f


@needs_proc
@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, 143), (signal.SIGHUP, 129),
                                        (signal.SIGINT, 130)])
def test_run_stopped_by_a_signal_says_so_in_one_line(tmp_path, sig, status):
    out = tmp_path / "run.nc"
    proc = _segen("run", "--cells", "1600", "--rtol", "1e-10", "-o", str(out))
    try:
        # numba's llvmlite is mapped once the command has started computing (the
        # handlers are installed before any heavy import)
        _wait_for(lambda: "llvmlite" in _maps(proc.pid) or proc.poll() is not None,
                  what="the run to start")
        time.sleep(0.5)
        assert proc.poll() is None
        os.kill(proc.pid, sig)
        stdout, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == status, err
    assert err.strip().splitlines()[-1] == f"segen: interrupted by {signal.Signals(sig).name}"
    assert "Traceback" not in err and stdout == ""
    assert list(tmp_path.iterdir()) == []  # no result, no temporary


def test_a_closed_stdout_ends_quietly(tmp_path):
    """``segen budget FILE | head -0``: no traceback, no path hint, the status of SIGPIPE."""
    z = np.linspace(0.0, 0.02, 12)
    ds = xr.Dataset({"phi_s": ("z", 0.8 - 30 * z), "u": ("z", 15 * z), "w": ("z", 0 * z),
                     "p": ("z", 300.0 + 14715 * (0.02 - z))},
                    coords={"z": ("z", z, {"units": "m"})},
                    attrs={"grain_density": 2500.0, "gravity": 9.81, "solids_fraction": 0.6,
                           "d_s": 1e-3, "d_l": 2e-3})
    ds.to_netcdf(tmp_path / "f.nc")
    for flags in ([], ["--json"]):
        r, w = os.pipe()
        os.close(r)  # the reader is gone before segen writes
        proc = subprocess.Popen([sys.executable, "-m", "segen.cli", "budget",
                                 str(tmp_path / "f.nc"), *flags], stdout=w,
                                stderr=subprocess.PIPE, text=True, env=_env())
        os.close(w)
        _, err = proc.communicate(timeout=WAIT)
        assert proc.returncode == 141, err
        assert err == "", err


def test_a_study_reports_its_wall_time_and_every_phase(finished_study, capsys):
    """The last line's time is the command's wall time (it was the runs' alone, 8.3 s of
    24.7 s), and the report announces its phases."""
    import re

    from segen.cli.main import main
    from segen.study.report import write_report
    from segen.study.studies import load_study, run_study

    study, out = finished_study
    start = time.perf_counter()
    assert main(["sweep", str(study), "-o", str(out), "--jobs", "1"]) == 0
    wall = time.perf_counter() - start
    line = capsys.readouterr().out.strip().splitlines()[-1]
    reported = float(re.search(r" in ([0-9.]+) s;", line).group(1))
    assert reported <= wall + 0.05 and wall - reported < 1.0, (reported, wall)
    phases: list[str] = []
    write_report(run_study(load_study(study), out, jobs=1), jobs=1, progress=phases.append)
    assert [p.split(":")[0] for p in phases] == ["report"] * 3
    assert "fits and checks of 3 runs" in phases[0] and "drawing the figures" in phases[1]
    assert phases[2].endswith("report.md")



def _run_probe(folder: Path, source: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``source`` as ``python -m probe`` (the way the CLI runs: see stop_signals)."""
    (folder / "probe.py").write_text(source)
    env = _env(PYTHONPATH=os.pathsep.join([str(folder), _env()["PYTHONPATH"]]))
    return subprocess.run([sys.executable, "-m", "probe", *args], env=env,
                          capture_output=True, text=True, timeout=60)


_PROBE = '''
import ctypes, sys
from segen.core.signals import Interrupted, stop_signals

# Python code run through PyRun_String, as a compiled module's initialisation runs it
# (numba's cache imports scipy on the way to a run), with the signal landing inside
run = ctypes.pythonapi.PyRun_String
run.restype = ctypes.py_object
run.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]
code = b"import os, signal, time\\nos.kill(os.getpid(), signal.SIGINT)\\ntime.sleep(5)\\n"
with stop_signals():
    try:
        run(code, 257, {}, {})  # 257: Py_file_input
    except (Interrupted, KeyboardInterrupt) as e:  # the old way: KeyboardInterrupt, 130
        print("stopped by", type(e).__name__, file=sys.stderr)
        sys.exit(130)
'''


def test_sigint_inside_code_run_by_pyrun_string_ends_with_status_130(tmp_path):
    # A KeyboardInterrupt that leaves PyRun_String sets CPython's
    # _Py_UnhandledKeyboardInterrupt, and `python -m` then ends itself by SIGINT at exit
    # (returncode -2) even though the interrupt was caught and 130 asked for: with
    # SIGINT as Interrupted the status is the one the command gives.
    r = _run_probe(tmp_path, _PROBE)
    assert "stopped by" in r.stderr, r.stderr
    assert r.returncode == 130, r.stderr  # not -2


_FINALISER_PROBE = '''
import os, signal, sys, time, weakref
from segen.core.signals import Interrupted, stop_signals


def land_here():  # the signal lands while a finaliser runs (as in llvmlite's)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(0.2)


class Handle:
    def __del__(self):
        land_here()


class Referent:
    pass


with stop_signals():
    try:
        if sys.argv[1] == "del":
            Handle()  # collected at once
        else:
            weakref.finalize(Referent(), land_here)  # called at once
        for _ in range(500):  # 5 s: long enough for the stop, far shorter than a hang
            time.sleep(0.01)
        print("not stopped", file=sys.stderr)
        sys.exit(0)
    except Interrupted as e:
        print("stopped by", e.signum, file=sys.stderr)
        sys.exit(e.exit_status)
'''


_CHILD_PROBE = '''
import os, signal, sys, time
from segen.core.signals import STOP_GRACE, child_signals


class Handle:
    def __del__(self):  # the stop lands in a finaliser: its SystemExit is dropped
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.2)


child_signals()
start = time.monotonic()
Handle()
while time.monotonic() - start < 4 * STOP_GRACE:
    time.sleep(0.01)
print("not stopped", file=sys.stderr)
'''


def test_a_figure_process_whose_stop_is_lost_still_ends(tmp_path):
    # a figure process's SystemExit dropped in a finaliser (or its exit stuck on a lock)
    # kept it alive, and its parent waits for it: it ends STOP_GRACE seconds after the stop
    start = time.monotonic()
    r = _run_probe(tmp_path, _CHILD_PROBE)
    elapsed = time.monotonic() - start
    assert "not stopped" not in r.stderr and r.returncode == 143, r.stderr
    assert STOP_GRACE <= elapsed < 3 * STOP_GRACE, elapsed


@pytest.mark.parametrize("where", ["del", "weakref"])
def test_a_stop_signal_inside_a_finaliser_is_not_lost(tmp_path, where):
    # Python prints and drops an exception raised in __del__ or a weakref callback; the
    # stop comes after it
    r = _run_probe(tmp_path, _FINALISER_PROBE, where)
    assert "stopped by 15" in r.stderr and "Exception ignored" not in r.stderr, r.stderr
    assert r.returncode == 143, r.stderr
