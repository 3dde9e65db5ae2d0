"""The compiled kernels of the benchmark's competitors (benchmarks/cvode/shear_cell.py).

``python -m pytest benchmarks/test_shear_cell.py`` (not part of ``make test``, whose
suite is ``tests/``): the numba right-hand side equals the numpy baseline's, and the
hand-derived banded Jacobian equals central differences of it; the right-hand side,
the budget terms, energies, time scales, output times and steady-state test of the
CVODE competitor's whole task equal segen's, and the terms obey the discrete budget
identities.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent / "cvode"))

import bench_paper_runs as bench  # noqa: E402
import shear_cell as sc  # noqa: E402

RUNS = [(0.8, 2.5), (0.4, 1.25), (1.6, 1.25), (0.5, 2.0)]


@pytest.mark.parametrize(("mu0", "R"), RUNS)
def test_rhs_equals_numpy_baseline(mu0: float, R: float) -> None:
    N = 50
    c = bench.baseline_constants(mu0, R)
    k = sc.pack(c, N)
    f = bench.baseline_rhs(c, N)
    for y in (bench.baseline_initial(c, N), sc.random_state(N, seed=3)):
        out = np.empty(2 * N)
        sc.rhs_into(y, k, out)
        ref = f(0.0, y)
        assert np.max(np.abs(out - ref)) <= 1e-13 * np.max(np.abs(ref))


@pytest.mark.parametrize(("mu0", "R"), RUNS)
def test_jacobian_equals_finite_differences(mu0: float, R: float) -> None:
    N = 50
    k = sc.pack(bench.baseline_constants(mu0, R), N)
    for seed in (1, 2):
        assert sc.check_jacobian(k, sc.random_state(N, seed)) < 1e-5


def test_band_storages_agree() -> None:
    N = 20
    k = sc.pack(bench.baseline_constants(0.8, 2.5), N)
    y = sc.random_state(N)
    n = 2 * N
    J = sc.dense_from_lapack(sc.jacobian_lapack(y, k))
    ldim, smu = 10, 6  # SUNDIALS' band matrix of bandwidths (3, 3)
    ab = np.empty(ldim * n)
    sc.jacobian_into(y, k, ab, ldim, 1, smu)
    for j in range(n):
        for i in range(max(0, j - 3), min(n, j + 4)):
            assert ab[j * ldim + i - j + smu] == J[i, j]
    # the rows SUNDIALS keeps for the LU's fill-in (super-diagonals 4 to 6) stay zero
    fill = ab.reshape(n, ldim)[:, : smu - 3]
    assert not fill.any()


# --- the budget terms, energies, time scales and steady test of the whole task ----------


def _segen_model(mu0: float, R: float, N: int):
    from segen.cell.model import ShearCell
    from segen.laws.parameters import paper_parameters

    return ShearCell(paper_parameters(mu0, R), N)


@pytest.mark.parametrize(("mu0", "R"), RUNS)
def test_rhs_equals_segen(mu0: float, R: float) -> None:
    """The equations are segen's, so that the budget terms can be compared with its."""
    N = 50
    k = sc.pack(bench.baseline_constants(mu0, R), N)
    model = _segen_model(mu0, R, N)
    for seed in (1, 2):
        y = sc.random_state(N, seed)
        out = np.empty(2 * N)
        sc.rhs_into(y, k, out)
        ref = model.rhs(0.0, y)
        for part in (slice(0, None, 2), slice(1, None, 2)):  # uh and phi rows apart
            assert np.max(np.abs(out[part] - ref[part])) <= 1e-12 * np.max(np.abs(ref[part]))


@pytest.mark.parametrize(("mu0", "R"), RUNS)
def test_budget_terms_equal_segen(mu0: float, R: float) -> None:
    """Each of the eight terms equals segen.cell.energetics' at random states, to
    round-off of the sum it is (relative to the sum of the magnitudes of its face
    contributions, from the terms at the state with every face flux made positive)."""
    from segen.cell.energetics import RATES, energies, rate_vector

    assert sc.TERMS == RATES
    N = 60
    c = bench.baseline_constants(mu0, R)
    k, b = sc.pack(c, N), sc.pack_budget(c, N)
    model = _segen_model(mu0, R, N)
    for seed in (1, 2, 3):
        y = sc.random_state(N, seed)
        mine = np.empty(8)
        sc.budget_terms_into(y, k, b, mine)
        ref = rate_vector(model, y)
        # a bound on the sums' round-off: the terms of a monotone state of the same
        # magnitudes (phi increasing upward: every face's contribution of one sign)
        ym = y.copy()
        ym[1::2] = np.sort(y[1::2])
        scale = np.empty(8)
        sc.budget_terms_into(ym, k, b, scale)
        scale = np.maximum(np.abs(scale), np.abs(ref))
        assert np.all(np.abs(mine - ref) <= 1e-12 * scale), (mine - ref) / scale
        E = np.empty(3)
        sc.energies_into(y, b, E)
        assert np.allclose(E, energies(model, y), rtol=1e-14, atol=0.0)
        assert sc.psi_gpd(y, k, b) == mine[1]


@pytest.mark.parametrize(("mu0", "R"), RUNS)
def test_budget_identities(mu0: float, R: float) -> None:
    """dE/dth of each energy from the right-hand side equals its budget's terms
    (dE_gp/dth = Psi_gps - Psi_gpd and the two kinetic budgets), to round-off."""
    N = 80
    c = bench.baseline_constants(mu0, R)
    k, b = sc.pack(c, N), sc.pack_budget(c, N)
    zh = (np.arange(N) + 0.5) / N
    for y in (sc.random_state(N, 5), sc.random_state(N, 6)):
        dy = np.empty(2 * N)
        sc.rhs_into(y, k, dy)
        terms = np.empty(8)
        sc.budget_terms_into(y, k, b, terms)
        t = dict(zip(sc.TERMS, terms, strict=True))
        uh, phi, duh, dphi = y[0::2], y[1::2], dy[0::2], dy[1::2]
        Fr2 = b[0]
        dgp = np.sum(dphi * zh) / N
        dk = Fr2 * np.sum(uh * duh) / N
        dks = 0.5 * Fr2 * np.sum(dphi * uh * uh + 2.0 * phi * uh * duh) / N
        gp = t["Psi_gps"] - t["Psi_gpd"]
        assert abs(dgp - gp) <= 1e-11 * (abs(t["Psi_gps"]) + abs(t["Psi_gpd"]))
        assert abs(dk - (t["Sigma_k"] - t["Psi_mu"])) <= 1e-12 * (t["Sigma_k"] + t["Psi_mu"])
        ks = t["Sigma_ks"] + t["Psi_ks"] - t["Psi_kd"] - t["Psi_mus"]
        mag = sum(abs(t[n]) for n in ("Sigma_ks", "Psi_ks", "Psi_kd", "Psi_mus"))
        assert abs(dks - ks) <= 1e-12 * mag


@pytest.mark.parametrize(("mu0", "R"), RUNS)
def test_time_scales_equal_segen(mu0: float, R: float) -> None:
    from segen.laws.numbers import time_scales
    from segen.laws.parameters import paper_parameters

    ts = time_scales(paper_parameters(mu0, R)).nondimensional()
    T_u, T_phi = sc.time_scales(bench.baseline_constants(mu0, R))
    assert T_u == pytest.approx(max(ts["momentum"], 1e-3), rel=1e-13)
    assert T_phi == pytest.approx(ts["relaxation"], rel=1e-13)


@pytest.mark.filterwarnings("ignore::segen.laws.segregation.ClosureRangeWarning")
def test_output_times_equal_segen() -> None:
    """The output times of a run are segen's (simulate's Dataset between th = 0 and the end)."""
    from segen.cell.simulation import simulate
    from segen.laws.parameters import paper_parameters

    t_max = 3.0e2
    ds = simulate(paper_parameters(0.8, 2.5), n_cells=30, t_max=t_max)
    t = ds["time"].values
    assert t[-1] == t_max  # not steady by then: every output time is in the Dataset
    np.testing.assert_array_equal(sc.output_times(t_max), t[1:-1])


def test_steady_test_equals_segen() -> None:
    """The steady test decides as segen's SteadyCriterion (its Python reference,
    tests/bdf_reference.reference_steady_test) on the same sequence of steps (a state
    relaxing with two modes, the slow one slower than T_phi so that the measured decay
    time matters)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from bdf_reference import reference_steady_test
    from segen.integrate.protocol import SteadyCriterion

    T_u, T_phi, tol = 0.5, 40.0, 1e-9
    crit = SteadyCriterion((T_u, T_phi), tol, t_min=5.0, safety=3.0, measured_group=1,
                           cap=100.0)
    ref = reference_steady_test(crit)
    sp = np.array([5.0, tol, 3.0, 100.0, T_u, T_phi])
    chk = np.zeros(1 + 2 * 4096)
    N = 6
    base = np.linspace(0.1, 0.9, 2 * N)

    def state(t: float) -> np.ndarray:
        y = base.copy()
        y[0::2] += 0.3 * np.exp(-t / T_u)
        y[1::2] += 0.2 * np.exp(-t / (7.0 * T_phi)) * np.linspace(1.0, 2.0, N)
        return y

    ts = np.concatenate([[0.0], np.geomspace(1e-3, 1e5, 3000)])
    decided = []
    for t_old, t in zip(ts[:-1], ts[1:], strict=True):
        y_old, y = state(t_old), state(t)
        mine = bool(sc.steady_test(t, t_old, y, y_old, sp, chk))
        theirs = ref(t, y, (y - y_old) / (t - t_old))
        assert mine == theirs, t
        decided.append(mine)
    assert any(decided) and not decided[0]
