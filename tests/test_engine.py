"""The compiled BDF engine on its own: a banded problem that is not the shear cell.

The engine is generic in its band widths and knows no physics; here it integrates the
manufactured linear system of :mod:`segen.integrate.examples` (one sub- and two
super-diagonals), whose solution, integrals and crossing time are known exactly, and
takes the steps of the reference BDF (tests/bdf_reference.py) on it.
"""

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from bdf_reference import BandedBDF
from segen.integrate.engine import Callbacks, change_D, integrate_banded
from segen.integrate.examples import (
    KL,
    KU,
    LinearArguments,
    _integrands,
    _jacobian,
    _rhs,
    linear_problem,
)
from segen.integrate.protocol import SignChange, SteadyCriterion
from segen.integrate.solver import integrate

N = 12
LEVEL = 0.2  # the first integrand is y_0 - LEVEL: its zero is the crossing watched
INTEGRATE = Path(__file__).resolve().parent.parent / "src" / "segen" / "integrate"


def problem():
    A, prob = linear_problem(N, LEVEL)
    return A, prob.args.band, prob


def y_initial():
    return np.linspace(1.0, 0.1, N)


def test_the_engine_integrates_a_band_other_than_the_cells_exactly():
    A, _, prob = problem()
    y0 = y_initial()
    out_t = np.array([0.01, 0.1, 0.5, 1.0, 2.0])
    res = integrate_banded(prob, y0, t_max=3.0, output_times=out_t, rtol=1e-10, atol=1e-12,
                           sign_change=SignChange("level", lambda t, y: y[0] - LEVEL,
                                                  direction=-1, component=0))
    assert res.status == "t_max" and list(res.t) == [0.0, *out_t, 3.0]
    exact = np.array([expm(A * t) @ y0 for t in res.t])
    np.testing.assert_allclose(res.y, exact, rtol=1e-7, atol=1e-10)
    # int_0^t y ds = A^-1 (e^{At} - I) y0
    Ainv = np.linalg.inv(A)
    ints = np.array([Ainv @ (expm(A * t) - np.eye(N)) @ y0 for t in res.t])
    np.testing.assert_allclose(res.integrals[:, 0], ints[:, 0] - LEVEL * res.t, rtol=1e-7,
                               atol=1e-10)
    np.testing.assert_allclose(res.integrals[:, 1], ints.sum(axis=1), rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(res.rates[:, 1], exact.sum(axis=1), rtol=1e-7, atol=1e-10)
    t_cross = brentq(lambda t: (expm(A * t) @ y0)[0] - LEVEL, 0.1, 3.0, xtol=1e-14)
    assert res.crossings["level"] == pytest.approx([t_cross], rel=1e-7)
    assert res.nfev > res.n_steps > 20 and res.nlu > 0 and res.njev >= 1
    assert res.n_rejected is not None and res.n_rejected >= 0
    # every rejection rescales; so do the changes of order and step size
    assert res.n_rescales is not None and res.n_rescales >= res.n_rejected


def _counting_reference_rescales(monkeypatch):
    """The reference BDF's calls of change_D, recorded (their factors) as it makes them.

    The reference rescales its one difference array where the engine rescales both of
    its own (state and quadrature): one count each.
    """
    import bdf_reference

    rescales = []

    def counted_change_D(D, order, factor):
        rescales.append(factor)
        change_D(D, order, factor)

    monkeypatch.setattr(bdf_reference, "change_D", counted_change_D)
    return rescales


def test_the_engine_takes_the_steps_of_the_reference_bdf_on_that_band(monkeypatch):
    rescales = _counting_reference_rescales(monkeypatch)
    _, ab, prob = problem()
    y0 = y_initial()
    crit = SteadyCriterion((1.0,), 1e-9, t_min=1.0)
    fast = integrate_banded(prob, y0, t_max=1e3, output_times=np.array([0.5, 5.0]),
                            rtol=1e-8, atol=1e-10, steady=crit)

    def fun(t, y):
        out = np.empty(N)
        _rhs(y, LinearArguments(ab, LEVEL), out)
        return out

    def integrand(t, y):
        out = np.empty(2)
        _integrands(y, LinearArguments(ab, LEVEL), out)
        return out

    slow = integrate(fun, y0, t_max=1e3, output_times=[0.5, 5.0], method=BandedBDF,
                     rtol=1e-8, atol=1e-10, jac_banded=lambda t, y: ab.copy(),
                     bandwidth=(KL, KU), steady=crit, integrand=integrand)
    assert fast.status == slow.status == "steady"
    assert (fast.n_steps, fast.nfev, fast.njev, fast.nlu) == (
        slow.n_steps, slow.nfev, slow.njev, slow.nlu)
    assert fast.n_rescales == len(rescales) > 0
    np.testing.assert_allclose(fast.t, slow.t, rtol=1e-12)
    np.testing.assert_allclose(fast.y, slow.y, rtol=1e-9, atol=1e-14)
    # Two quadratures of the same integrands on the same steps: the engine's BDF formula
    # (quadrature components) and the reference's Lobatto rule on its dense output. Each
    # is within its integration error of the exact integrals (the engine's: 1e-7 in
    # test_the_engine_integrates_a_band_other_than_the_cells_exactly), so they agree to
    # the order of the tolerance, not to the last bits.
    scale = slow.abs_integrals[-1]
    assert np.all(np.abs(fast.integrals - slow.integrals) <= 10 * 1e-8 * scale)


def test_the_engine_counts_every_rescale_the_reference_makes(monkeypatch):
    """Rejected steps and the last step cut at t_max rescale too: counted as the reference.

    A first step far too large is rejected by the error test (and halved after failed
    Newton iterations) several times; with no steady test the run ends at t_max, whose
    step is cut to land on it.
    """
    rescales = _counting_reference_rescales(monkeypatch)
    _, ab, prob = problem()
    y0 = y_initial()
    fast = integrate_banded(prob, y0, t_max=2.5, output_times=np.array([0.5]), rtol=1e-8,
                            atol=1e-10, first_step=5.0)

    def fun(t, y):
        out = np.empty(N)
        _rhs(y, LinearArguments(ab, LEVEL), out)
        return out

    slow = integrate(fun, y0, t_max=2.5, output_times=[0.5], method=BandedBDF, rtol=1e-8,
                     atol=1e-10, jac_banded=lambda t, y: ab.copy(), bandwidth=(KL, KU),
                     first_step=5.0)
    assert fast.status == slow.status == "t_max" and fast.t[-1] == slow.t[-1] == 2.5
    assert (fast.n_steps, fast.nfev, fast.njev, fast.nlu) == (
        slow.n_steps, slow.nfev, slow.njev, slow.nlu)
    assert fast.n_rejected is not None and fast.n_rejected >= 3
    # the rejections rescale by factors below 1, the order changes mostly by more
    assert sum(f < 1 for f in rescales) >= fast.n_rejected
    assert fast.n_rescales == len(rescales) >= fast.n_rejected


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
    return found


@pytest.mark.parametrize("module", sorted(p.name for p in INTEGRATE.glob("*.py")))
def test_the_integrators_import_no_physics(module):
    segen = {m for m in _imports(INTEGRATE / module) if m.split(".")[0] == "segen"}
    assert {m.split(".")[1] for m in segen} <= {"core", "integrate"}, segen


def test_importing_the_engine_loads_no_physics():
    code = ("import sys, segen.integrate.engine, segen.integrate.solver; print(sorted(m for m "
            "in sys.modules if m.split('.')[:2] in (['segen', 'cell'], ['segen', 'laws'], "
            "['segen', 'energy'])))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_a_record_class_has_one_set_of_callbacks():
    from segen.integrate.engine import register_callbacks

    register_callbacks(LinearArguments, Callbacks(_rhs, _jacobian, _integrands))  # again: fine
    with pytest.raises(ValueError, match="already has other callbacks"):
        register_callbacks(LinearArguments, Callbacks(_rhs, _rhs, _integrands))


def test_the_engine_compiled_for_the_cell_is_loaded_from_the_cache():
    # the callbacks are resolved at compile time, never passed as values: a dispatcher
    # passed as a value would make numba refuse to cache the engine
    code = ("import numpy as np\n"
            "from segen.cell.model import ShearCell\n"
            "from segen.cell.stepper import run_shear_cell\n"
            "from segen.integrate.engine import run_loop\n"
            "from segen.laws.parameters import paper_parameters\n"
            "m = ShearCell(paper_parameters(0.8, 2.5), 20)\n"
            "run_shear_cell(m, m.initial_state(), t_max=1.0, output_times=np.array([0.5]),"
            " rtol=1e-5, atol=1e-7)\n"
            "print(sum(run_loop.stats.cache_hits.values()),"
            " sum(run_loop.stats.cache_misses.values()))\n")
    runs = [subprocess.run([sys.executable, "-c", code],
                           capture_output=True, text=True, timeout=900) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr
    assert runs[1].stdout.split() == ["1", "0"]
