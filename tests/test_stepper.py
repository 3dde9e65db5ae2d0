"""The compiled engine on the shear cell against the reference BDF driven from Python, and
the records (quadrature, outputs, steady test) both share."""

import json

import numpy as np
import pytest

from bdf_reference import BandedBDF, reference_steady_test
from segen.cell.energetics import RATES, energy_change, rate_vector
from segen.cell.model import ShearCell
from segen.cell.simulation import simulate
from segen.cell.stepper import run_shear_cell
from segen.integrate.banded import band_lu, band_solve_inplace
from segen.integrate.banded import band_solve_33 as _band_solve_33
from segen.integrate.protocol import LOBATTO_NODES as _LOB_NODES
from segen.integrate.protocol import LOBATTO_WEIGHTS as _LOB_W
from segen.integrate.protocol import cubic_weights as _cubic_weights
from segen.integrate.protocol import steady_test
from segen.integrate.solver import SignChange, SteadyCriterion, integrate
from segen.laws.parameters import paper_parameters


def _both(mu0, R, n_cells, rtol, t_max, steady_tol=1e-9):
    model = ShearCell(paper_parameters(mu0, R), n_cells)
    y0 = model.initial_state()
    crit = SteadyCriterion((0.05, 2.0e3), steady_tol, t_min=0.5, measured_group=1)
    out_t = np.logspace(-3, np.log10(t_max), 40)
    phase = SignChange("phase", lambda t, y: float(rate_vector(model, y)[1]), direction=-1,
                       t_min=0.5, component=1)
    fast = run_shear_cell(model, y0, t_max=t_max, output_times=out_t, rtol=rtol,
                          atol=rtol / 100, steady=crit, sign_change=phase)
    slow = integrate(model.rhs, y0, t_max=t_max, output_times=out_t, method=BandedBDF,
                     rtol=rtol, atol=rtol / 100, jac_banded=model.jacobian_banded,
                     bandwidth=model.bandwidth, steady=crit,
                     integrand=lambda t, y: rate_vector(model, y), sign_changes=[phase])
    return model, fast, slow


@pytest.mark.parametrize("n", [3, 7, 8, 9, 10, 13, 64, 400])
def test_register_band_solve_is_the_banded_solve_to_the_last_bit(n):
    # The solve of the Newton iteration keeps the band in registers; it must perform the
    # same operations as segen.integrate.bdf's solve, pivoting included, for any size.
    rng = np.random.default_rng(n)
    pivoted = 0
    for scale in (0.1, 1.0, 10.0):
        J = rng.normal(size=(7, n)) * scale
        ab, piv = band_lu(J, 1.0, 3, 3)
        pivoted += int(np.sum(piv != np.arange(n)))
        b = rng.normal(size=n)
        x_ref, x = b.copy(), b.copy()
        band_solve_inplace(ab, piv, x_ref, 3, 3)
        _band_solve_33(ab, piv, x)
        np.testing.assert_array_equal(x, x_ref)
        A = np.eye(n) - sum(np.diag(J[3 - k, max(k, 0):n + min(k, 0)], k) for k in range(-3, 4))
        bound = 1e-9 * np.abs(b).max() * np.linalg.cond(A)
        np.testing.assert_allclose(A @ x, b, rtol=0, atol=bound)
    assert pivoted > 0  # the row interchanges were exercised


def test_compiled_loop_takes_the_steps_of_banded_bdf():
    # The same algorithm with the same linear algebra: the same steps and evaluations.
    # Only the last bits of pow() differ (numpy's and LLVM's) in the step-size factors;
    # over ~700 steps that moves the end time by ~1e-7 relative.
    model, fast, slow = _both(0.4, 1.25, 60, 1e-6, 1e6)
    assert fast.status == slow.status == "steady"
    assert (fast.n_steps, fast.nfev, fast.njev, fast.nlu) == (
        slow.n_steps, slow.nfev, slow.njev, slow.nlu)
    np.testing.assert_array_equal(fast.t[:-1], slow.t[:-1])  # the requested outputs
    assert fast.t[-1] == pytest.approx(slow.t[-1], rel=1e-6)
    np.testing.assert_allclose(fast.y, slow.y, rtol=1e-6, atol=1e-9)
    # The integrals: the engine's BDF quadrature (one evaluation a step) against the
    # reference's Lobatto rule on its dense output, two quadratures of the same steps,
    # agree to the order of the tolerance (rtol 1e-6)...
    scale = slow.abs_integrals[-1]
    assert np.all(np.abs(fast.integrals - slow.integrals) <= 10 * 1e-6 * scale)
    # ...and the engine's closes the GPE budget, whose energy is linear in the state,
    # to the Newton iteration's residual: int (Psi_gps - Psi_gpd) dt = E_gp(t) - E_gp(0)
    dE = energy_change(model, fast.y, fast.y[0])[:, 0]
    k_gps, k_gpd = RATES.index("Psi_gps"), RATES.index("Psi_gpd")
    gp = fast.integrals[:, k_gps] - fast.integrals[:, k_gpd]
    gp_scale = fast.abs_integrals[:, k_gps] + fast.abs_integrals[:, k_gpd]
    assert np.all(np.abs(gp - dE) <= 1e-9 * gp_scale[-1])
    # the Lobatto rule of the reference closes it only to its quadrature error
    gp_ref = slow.integrals[:, k_gps] - slow.integrals[:, k_gpd]
    assert np.max(np.abs(gp - dE)) < np.max(np.abs(gp_ref - energy_change(
        model, slow.y, slow.y[0])[:, 0]))
    assert fast.crossings["phase"] == pytest.approx(slow.crossings["phase"], rel=1e-8)
    assert len(fast.crossings["phase"]) == 1
    # the budget terms kept at the outputs are those of the recorded states
    np.testing.assert_allclose(fast.rates, [rate_vector(model, y) for y in fast.y],
                               rtol=1e-13, atol=1e-300)


def test_runs_that_end_at_t_max_end_there():
    _, fast, slow = _both(0.8, 2.5, 40, 1e-5, 50.0)
    assert fast.status == slow.status == "t_max"
    assert fast.t[-1] == slow.t[-1] == 50.0
    assert fast.n_steps == slow.n_steps


def test_output_weights_integrate_cubics_exactly():
    np.testing.assert_allclose(_cubic_weights(1.0), _LOB_W, rtol=1e-14)
    for s in (0.0, 0.3, 0.77, 1.0):
        w = _cubic_weights(s)
        for k in range(4):
            assert w @ _LOB_NODES**k == pytest.approx(s ** (k + 1) / (k + 1), abs=1e-15)


def test_simulate_uses_the_compiled_loop_and_other_methods_remain():
    prm = paper_parameters(0.4, 1.25)
    a = simulate(prm, n_cells=40, rtol=1e-5, t_max=100.0)
    b = simulate(prm, n_cells=40, rtol=1e-5, t_max=100.0, method="BDF")
    sa, sb = (json.loads(d.attrs["solver"]) for d in (a, b))
    assert sa["method"] == "BandedBDF" and sb["method"] == "BDF"
    assert sa["n_steps"] == sb["n_steps"]  # scipy's BDF, step for step
    np.testing.assert_allclose(a["phi"].values[-1], b["phi"].values[-1], rtol=1e-7)


def test_progress_and_wall_time_limit():
    seen = []
    ds = simulate(paper_parameters(0.8, 2.5), n_cells=40, rtol=1e-5, t_max=1e3,
                  progress=seen.append)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(float(ds.time[-1]))
    ds = simulate(paper_parameters(0.8, 2.5), n_cells=40, rtol=1e-5, t_max=1e6,
                  max_wall_time=1e-3)
    assert '"status": "wall_time"' in ds.attrs["summary"]
    assert float(ds.time[-1]) < 1.0


def test_compiled_steady_criterion_is_the_python_one():
    # the same rule on the same sequence of steps: a slow mode in group 1 whose decay
    # time is measured, a fast one in group 0; the Python one is the tests' reference
    crit = SteadyCriterion((0.5, 3.0), 1e-9, t_min=1.0, measured_group=1, cap=100.0)
    test = reference_steady_test(crit)
    sp, chk = crit.as_array(), np.zeros(1 + 2 * 64)
    rng = np.random.default_rng(5)
    w = rng.uniform(0.5, 1.5, 10)

    def state(t):
        y = np.empty(10)
        y[0::2] = w[0::2] * np.exp(-t / 0.5)
        y[1::2] = w[1::2] * np.exp(-t / 40.0)  # slower than the given 3.0
        return y

    ts = np.cumsum(rng.uniform(0.05, 1.5, 2000))
    stops_py = stops_nb = None
    for t_old, t in zip(ts[:-1], ts[1:], strict=True):
        y_old, y = state(t_old), state(t)
        if stops_py is None and test(t, y, (y - y_old) / (t - t_old)):
            stops_py = t
        if stops_nb is None and steady_test(t, t_old, y, y_old, sp, chk):
            stops_nb = t
    assert stops_py is not None and stops_py == stops_nb
    # it stopped on the measured decay time (40), not on the given one (3): the rate
    # w/40 exp(-t/40) times 3 T falls below 1e-9 at these times
    a = w[1::2].max() / 40.0
    t_given, t_meas = 40.0 * np.log(a * 3 * 3.0 / 1e-9), 40.0 * np.log(a * 3 * 40.0 / 1e-9)
    assert 0.5 * (t_given + t_meas) < stops_py < t_meas + 10.0
