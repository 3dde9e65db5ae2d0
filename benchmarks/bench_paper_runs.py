"""CPU time of the 18 paper runs: segen against a competent scipy solver and against the
strongest competitor a skilled user can assemble (numba + SUNDIALS CVODE).

The baseline is what a user who knows scipy writes for this model in an afternoon
(:func:`baseline_rhs`, :func:`solve_baseline`): a self-contained numpy right-hand side
of the shear-cell equations written from the paper (no segen inside it), the same
finite-volume discretisation and start-from-rest stress regularisation as
``docs/model.md``, and ``scipy.integrate.solve_ivp(method="BDF")`` with the banded
``jac_sparsity`` pattern (finite-difference Jacobian by column groups), from the
graded start at rest to ``th = t_end``.

The compiled competitors integrate the same equations with a numba right-hand side
and an analytic banded Jacobian derived by hand (``benchmarks/cvode/shear_cell.py``,
no segen inside; checked here against :func:`baseline_rhs` and against central
differences): ``scipy+nb`` with ``solve_ivp(method="BDF")`` and a sparse Jacobian,
``CVODE`` with SUNDIALS CVODE (BDF, banded direct solver) through ``sundials4py``,
which needs Python >= 3.12 and so runs as a worker process in its own environment
(``.venv-cvode``, ``benchmarks/cvode/requirements.txt``; ``make bench`` creates it;
without it the column is left out). CVODE runs in the setting :data:`CVODE_SETTING`,
a new Jacobian and Newton matrix at every step: its defaults and the looser settings
stall at th ~ 1e-6 of the start from rest (``--cvode-survey all`` shows it). It has two
columns: ``CVODE`` integrates the state only, to the end time; ``CVODE-w`` does
segen's whole task (below) with CVODE's own means (``worker.py``, ``solve_whole``):
the eight budget terms (``shear_cell.budget_terms_into``, checked against segen's in
``benchmarks/test_shear_cell.py``) integrated as CVODES quadratures, not in the error
test (``--cvode-quad-errcon`` puts them in), the energies, terms and integrals at
segen's output times from CVODE's interpolants, the phase time by CVODE's root
finding, and segen's steady stop tested after every step (``CV_ONE_STEP``); its
phase time, energies and integrals are compared with segen's run by run.

segen is timed through its public path, :func:`segen.cell.simulation.simulate`, with
everything ``segen run`` computes: the energetics quadrature on every step, the
phase-time root finding, the steady-state test and the ``xarray.Dataset``. It stops
at its steady criterion (``steady_tol`` 1e-9) or at the baseline's end time, whichever
comes first. Its **floor** is its own count of kernel calls (right-hand sides, solves,
Jacobians, LU factorisations, budget-term evaluations, steps, rescalings of the
difference arrays; :func:`segen_counts`)
times the cost of each of its compiled kernels called in isolation at the run's grid
(:func:`kernel_timer`): what the run would cost with no overhead around the kernels.
The costs are measured again right before each timed segen repeat, and a run's floor
takes the median of its measurements, as its time takes the median of its repeats:
measured once at the start, the floor of a run timed minutes later carried the
machine's drift between the two (the same bench gave 1.59 and 2.13 for the median
ratio, back to back).

All are checked against the semi-analytic steady state
(:func:`segen.cell.steady.steady_state`): ``|E_gp - E_gp exact|`` must be below 1e-4.
Comparison column, timed once: scipy's LSODA with ``lband``/``uband`` on the
baseline right-hand side (``--no-lsoda`` leaves it out).

Throughput (the last table): ``segen.simulate_many`` runs ``--throughput-copies``
copies of the paper runs at 100 and at 200 cells, in one process and on one worker
process per core, and the table gives runs per second of wall clock for each whole
call, the workers' start-up included.

Each run is timed ``--repeat`` times (process CPU time, which on a shared machine
is far steadier than wall time, and equal to it on an idle one: all solvers here are
single-threaded; the CVODE worker times itself the same way), the solvers in a
rotated order in each repeat, and the median kept; the ratios are of medians
measured side by side in this one run of the script. Run ``make bench`` or
``python benchmarks/bench_paper_runs.py [--cells 200 --rtol 1e-6 --repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

# --- the competent baseline: no segen below this line until `segen_run` -------------

#: The paper's table (tab:params) with the continuous regularisation of mu(I):
#: I1 = 0.004 and A from continuity (docs/model.md section 5).
PAPER = dict(mu1=0.342, mu2=0.557, I0=0.069, mu_inf=0.05, alpha=1.9, I1=0.004,
             d_l=143e-6, rho=2500.0, Phi=0.6, p0=300.0, u0=0.2, chi=0.0075,
             cA=0.108, cB=0.374, cE=2.096, g=9.81, phibar=0.5, I_reg=1e-10)


def _mu_high(I: Any, c: dict[str, float]) -> Any:
    return (c["mu1"] * c["I0"] + c["mu2"] * I + c["mu_inf"] * I * I) / (I + c["I0"])


def baseline_constants(mu0: float, R: float) -> dict[str, float]:
    """The constants of one run: depth, and A of the regularised branch by continuity."""
    c = dict(PAPER, mu0=mu0, R=R)
    c["h"] = (mu0 / c["mu1"] - 1.0) * c["p0"] / (c["rho"] * c["g"] * c["Phi"])
    c["A"] = c["I1"] * math.exp(c["alpha"] / _mu_high(c["I1"], c) ** 2)
    # relaxation time of the linearised concentration equation, h^2/D0/(pi^2 + Pe^2/4),
    # in units of h/u0: the run must last many of these to be steady
    a = R - 1.0
    S = a + c["cE"] * (1.0 - c["phibar"]) * a * a
    dbar = c["d_l"] * (1.0 - (1.0 - 1.0 / R) * c["phibar"])
    D0 = c["cA"] * c["u0"] / c["h"] * dbar * dbar
    Pe = c["cB"] * c["rho"] * c["g"] * c["h"] * S / (c["cA"] * c["p0"])
    c["T_relax"] = c["h"] ** 2 / D0 / (math.pi**2 + Pe**2 / 4) * c["u0"] / c["h"]
    return c


def baseline_end(mu0: float, R: float, t_end: float) -> float:
    """``max(t_end, 20 T_relax)`` [th]: th = 1e6 is 5 relaxation times short of steady
    for mu0 = 1.6, R = 1.25 (E_gp still 1e-3 off there), so that run goes further."""
    return max(t_end, 20.0 * baseline_constants(mu0, R)["T_relax"])


def baseline_rhs(c: dict[str, float], N: int):
    """``dy/dth`` of the interleaved state ``[uh_0, phi_0, uh_1, ...]`` (numpy only).

    ``rho Phi du/dt = d tau/dz``, ``tau = mubar(I_e) p I/I_e sign(du/dz)``,
    ``dphi/dt = d/dz [f phi (1 - phi) + D dphi/dz]`` with ``f = cB rho g |du/dz|
    dbar^2 S(phi)/p`` and ``D = cA |du/dz| dbar^2``; u = 0 at the base, u0 at the top,
    no flux through the walls; th = t u0/h.
    """
    h, u0, p, rho = c["h"], c["u0"], c["p0"], c["rho"]
    dz = h / N
    spacing = np.full(N + 1, dz)
    spacing[0] = spacing[-1] = 0.5 * dz
    a_u = h / (u0 * u0 * rho * c["Phi"])
    a_phi = h / u0
    sq = math.sqrt(p / rho)
    lnA, I1, alpha = math.log(c["A"]), c["I1"], c["alpha"]
    Rm = 1.0 / (1.0 - c["chi"])
    aR = c["R"] - 1.0
    du = np.empty(N + 1)
    phif = np.empty(N + 1)
    dphi = np.zeros(N + 1)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        uh, phi = y[0::2], y[1::2]
        du[0], du[1:-1], du[-1] = uh[0], np.diff(uh), 1.0 - uh[-1]
        gd = du * (u0 / spacing)
        phif[0], phif[1:-1], phif[-1] = phi[0], 0.5 * (phi[1:] + phi[:-1]), phi[-1]
        dphi[1:-1] = np.diff(phi) / dz
        dbar = c["d_l"] * (1.0 - (1.0 - 1.0 / c["R"]) * phif)
        agd = np.abs(gd)
        I = agd * dbar / sq
        Ie = np.sqrt(I * I + c["I_reg"] ** 2)
        low = Ie <= I1
        mu = np.empty_like(Ie)
        mu[low] = np.sqrt(alpha / (lnA - np.log(Ie[low])))
        mu[~low] = _mu_high(Ie[~low], c)
        tau = (1.0 - c["chi"] * phif) * Rm * mu * p * np.sign(gd) * I / Ie
        S = aR + c["cE"] * (1.0 - phif) * aR * aR
        f = c["cB"] * rho * c["g"] * agd * dbar * dbar * S / p
        D = c["cA"] * agd * dbar * dbar
        flux = f * phif * (1.0 - phif) + D * dphi
        flux[0] = flux[-1] = 0.0
        out = np.empty_like(y)
        out[0::2] = a_u * np.diff(tau) / dz
        out[1::2] = a_phi * np.diff(flux) / dz
        return out

    return rhs


def baseline_initial(c: dict[str, float], N: int) -> np.ndarray:
    """At rest, small grains on top of an interface at zh = 1 - phibar (cut cell exact)."""
    edges = np.linspace(0.0, 1.0, N + 1)
    zi = 1.0 - c["phibar"]
    phi = np.clip((edges[1:] - zi) / (edges[1:] - edges[:-1]), 0.0, 1.0)
    y = np.zeros(2 * N)
    y[1::2] = phi
    return y


def band_sparsity(N: int, width: int = 3):
    """The banded pattern of the interleaved Jacobian (3 sub- and super-diagonals)."""
    from scipy.sparse import diags

    n = 2 * N
    return diags([np.ones(n - abs(k)) for k in range(-width, width + 1)],
                 list(range(-width, width + 1)), format="csc")


def baseline_egp(y: np.ndarray) -> float:
    """``E_gp = int phi zh dzh`` by the midpoint rule over cells."""
    phi = y[1::2]
    N = phi.size
    return float(np.sum(phi * (np.arange(N) + 0.5) / N) / N)


def solve_baseline(mu0: float, R: float, N: int, rtol: float, atol: float, t_end: float,
                   method: str = "BDF") -> tuple[float, Any]:
    """One baseline run; returns (wall seconds, solve_ivp result)."""
    c = baseline_constants(mu0, R)
    rhs = baseline_rhs(c, N)
    y0 = baseline_initial(c, N)
    t_end = baseline_end(mu0, R, t_end)
    opts: dict[str, Any] = (dict(jac_sparsity=band_sparsity(N)) if method == "BDF"
                            else dict(lband=3, uband=3))
    t0 = time.process_time()
    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, rtol=rtol, atol=atol, **opts)
    wall = time.process_time() - t0
    if not sol.success:
        raise SystemExit(f"baseline {method} failed for mu0 = {mu0}, R = {R}: {sol.message}")
    return wall, sol


# --- the compiled competitors: numba right-hand side, analytic banded Jacobian ----------
#
# benchmarks/cvode/shear_cell.py: the baseline's equations as numba kernels and their
# Jacobian derived by hand (no segen), integrated by scipy's BDF in this process and by
# SUNDIALS CVODE (sundials4py, Python >= 3.12) in a worker process of its own
# environment, .venv-cvode (benchmarks/cvode/requirements.txt; `make bench` creates it).

CVODE_DIR = Path(__file__).resolve().parent / "cvode"
CVODE_PYTHON = Path(__file__).resolve().parents[1] / ".venv-cvode" / "bin" / "python"
#: CVODE's setting in the timed column (benchmarks/cvode/worker.py, SETTINGS): a new
#: Jacobian and Newton matrix at every step, the one setting that finished all 18 runs.
CVODE_SETTING = "every-step"
#: The steady-state tolerance of the whole task: ``segen run``'s default (RunOptions).
STEADY_TOL = 1e-9


def _shear_cell() -> Any:
    """The compiled kernels (benchmarks/cvode/shear_cell.py)."""
    if str(CVODE_DIR) not in sys.path:
        sys.path.insert(0, str(CVODE_DIR))
    import shear_cell  # type: ignore[import-not-found]

    return shear_cell


def check_compiled(N: int) -> tuple[float, float]:
    """The compiled kernels against :func:`baseline_rhs` and against finite differences.

    Returns the largest difference of the compiled right-hand side from the numpy one
    (relative to the largest entry; at the graded start and at a random sheared state,
    for three runs) and the largest error of the analytic Jacobian against central
    differences of the compiled right-hand side at the random state
    (``shear_cell.check_jacobian``).
    """
    sc = _shear_cell()
    d_rhs = d_jac = 0.0
    for mu0, R in ((0.8, 2.5), (0.4, 1.25), (1.6, 1.25)):
        c = baseline_constants(mu0, R)
        k = sc.pack(c, N)
        f = baseline_rhs(c, N)
        y_rand = sc.random_state(N)
        for y in (baseline_initial(c, N), y_rand):
            out = np.empty(2 * N)
            sc.rhs_into(y, k, out)
            ref = f(0.0, y)
            d_rhs = max(d_rhs, float(np.max(np.abs(out - ref)) / np.max(np.abs(ref))))
        d_jac = max(d_jac, sc.check_jacobian(k, y_rand))
    return d_rhs, d_jac


def solve_scipy_numba(mu0: float, R: float, N: int, rtol: float, atol: float,
                      t_end: float) -> tuple[float, Any]:
    """``solve_ivp(method="BDF")`` on the compiled right-hand side with the analytic
    Jacobian as a sparse matrix (its CSC structure built once, the values scattered
    into it at each call); returns (CPU seconds, solve_ivp result)."""
    from scipy.sparse import csc_matrix

    sc = _shear_cell()
    c = baseline_constants(mu0, R)
    k = sc.pack(c, N)
    y0 = baseline_initial(c, N)
    t_end = baseline_end(mu0, R, t_end)
    n = 2 * N
    # band slot (3 + i - j, j) of every nonzero, in CSC order (column by column)
    cols = np.repeat(np.arange(n), 7)
    rows = cols + np.tile(np.arange(-3, 4), n)
    keep = (rows >= 0) & (rows < n)
    rows, cols = rows[keep], cols[keep]
    flat = (3 + rows - cols) * n + cols
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n))])

    def fun(t: float, y: np.ndarray) -> np.ndarray:
        out = np.empty(n)
        sc.rhs_into(y, k, out)
        return out

    def jac(t: float, y: np.ndarray) -> Any:
        ab = sc.jacobian_lapack(y, k).ravel()
        return csc_matrix((ab[flat], rows, indptr), shape=(n, n))

    t0 = time.process_time()
    sol = solve_ivp(fun, (0.0, t_end), y0, method="BDF", rtol=rtol, atol=atol, jac=jac)
    wall = time.process_time() - t0
    if not sol.success:
        raise SystemExit(f"scipy + numba failed for mu0 = {mu0}, R = {R}: {sol.message}")
    return wall, sol


class CvodeWorker:
    """The CVODE competitor (benchmarks/cvode/worker.py) in its own interpreter.

    One request per line on its stdin, one JSON answer per line on its stdout; it
    times each integration itself (its process CPU time) and returns the final state.
    """

    def __init__(self, python: Path) -> None:
        # absolute, not resolved (a venv's python is a link to its base interpreter): a
        # relative path would be taken relative to cwd, CVODE_DIR
        self.proc = subprocess.Popen([str(python.absolute()), str(CVODE_DIR / "worker.py")],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, cwd=CVODE_DIR)
        self.info = self.ask(cmd="info")

    def ask(self, **request: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit("the CVODE worker ended without answering")
        return dict(json.loads(line))

    def solve(self, mu0: float, R: float, N: int, rtol: float, atol: float, t_end: float,
              setting: str = CVODE_SETTING) -> dict[str, Any]:
        """One run; the answer with ``E_gp`` of the final state (None if it failed)."""
        sc = _shear_cell()
        c = baseline_constants(mu0, R)
        ans = self.ask(cmd="run", k=sc.pack(c, N).tolist(), y0=baseline_initial(c, N).tolist(),
                       t_end=baseline_end(mu0, R, t_end), rtol=rtol, atol=atol, setting=setting)
        y_end = ans.pop("y_end", None)
        ans["E_gp"] = None if y_end is None else baseline_egp(np.array(y_end))
        return ans

    def solve_whole(self, mu0: float, R: float, N: int, rtol: float, atol: float,
                    t_end: float, setting: str = CVODE_SETTING,
                    quad_errcon: bool = False) -> dict[str, Any]:
        """One run of the whole task (worker.py, ``solve_whole``): the state, the eight
        budget terms integrated as CVODES quadratures, the energies at segen's output
        times, the phase time by root finding and the steady stop of ``segen run``
        (``steady_tol`` :data:`STEADY_TOL`, the time scales of
        ``shear_cell.time_scales``, no test before ten momentum times); the answer with
        ``E_gp`` of the final state (None if it failed)."""
        sc = _shear_cell()
        c = baseline_constants(mu0, R)
        t_run = baseline_end(mu0, R, t_end)
        T_u, T_phi = sc.time_scales(c)
        ans = self.ask(cmd="whole", k=sc.pack(c, N).tolist(), b=sc.pack_budget(c, N).tolist(),
                       y0=baseline_initial(c, N).tolist(), t_end=t_run, rtol=rtol, atol=atol,
                       setting=setting, scales=[T_u, T_phi], t_min=10.0 * T_u,
                       steady_tol=STEADY_TOL, out_t=sc.output_times(t_run).tolist(),
                       quad_errcon=quad_errcon)
        y_end = ans.pop("y_end", None)
        ans["E_gp"] = None if y_end is None else baseline_egp(np.array(y_end))
        return ans

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


# --- segen, through its public path ---------------------------------------------------


def segen_run(mu0: float, R: float, N: int, rtol: float, atol: float,
              t_end: float) -> tuple[float, dict[str, Any], Any]:
    """One ``segen.cell.simulation.simulate`` run (what ``segen run`` does): (CPU seconds,
    summary, Dataset)."""
    from segen.cell.simulation import simulate
    from segen.core.io import summary_of
    from segen.laws.parameters import paper_parameters

    prm = paper_parameters(mu0, R)
    t0 = time.process_time()
    ds = simulate(prm, n_cells=N, rtol=rtol, atol=atol, t_max=t_end)
    wall = time.process_time() - t0
    return wall, summary_of(ds), ds


# --- segen's floor: its counts times the cost of each compiled kernel --------------------

#: The kernels of segen's compiled engine (segen.integrate.engine with the callbacks of
#: segen.cell.stepper) and what one call is.
KERNELS = {
    "rhs": "right-hand side (stepper._rhs_cb -> model._rhs_into)",
    "solve": "banded solve (banded.band_solve_33)",
    "jac": "banded Jacobian (stepper._jacobian_cb -> model._jacobian_into)",
    "lu": "banded LU of I - cJ (banded.band_lu_into)",
    "energetics": "budget terms (stepper._rates_cb -> energetics._rate_kernel_into)",
    "step": "step bookkeeping: prediction, update of the state's and the quadrature's "
            "difference arrays (engine)",
    "rescale": "a new step size or order: both difference arrays rescaled "
               "(engine._rescale), and the order norms that precede a new order (charged "
               "to every rescale: the rejections have none)",
}


def segen_rescales(mu0: float, R: float, N: int, rtol: float, atol: float,
                   t_end: float, n_steps: int) -> int:
    """How often the run of :func:`segen_run` rescaled its difference arrays.

    The count is the engine's (``Integration.n_rescales``), which the Dataset does not
    record: the same run is made again, untimed, through the integration of
    ``simulate`` (the counts of a run are deterministic); ``n_steps``, the timed run's
    steps, checks that it is the same run.
    """
    from segen.cell.options import RunOptions
    from segen.cell.simulation import _integrate
    from segen.laws.parameters import paper_parameters

    opts = RunOptions.from_mapping(dict(n_cells=N, rtol=rtol, atol=atol,
                                        t_max=t_end)).resolved()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, res, _ = _integrate(paper_parameters(mu0, R), opts, None)
    if res.n_steps != n_steps:
        raise RuntimeError(f"the run counted for its rescales took {res.n_steps} steps, "
                           f"the timed run {n_steps}: not the same run")
    assert res.n_rescales is not None
    return res.n_rescales


def segen_counts(summ: dict[str, Any], ds: Any, rescales: int) -> dict[str, int]:
    """How often a segen run called each kernel of :data:`KERNELS`, from its Dataset.

    ``nfev``, ``njev``, ``nlu`` and ``n_steps`` are the solver statistics the Dataset
    records (``ds.attrs["solver"]``, also in the summary). A Newton iteration is one
    right-hand side and one solve; two right-hand sides choose the first step and
    precede no solve. The budget terms are evaluated once at th = 0, once a step (at its
    end: the engine integrates them by the step's BDF formula) and once per output time
    (``ds.time`` less th = 0 and the end state); the phase time's root finding (about
    ten evaluations, from Python) is not counted. ``rescales`` is
    :func:`segen_rescales` of the run (a run rescales on about a fifth of its steps).
    """
    n_time = int(ds.sizes["time"])
    return dict(rhs=int(summ["nfev"]), solve=int(summ["nfev"]) - 2, jac=int(summ["njev"]),
                lu=int(summ["nlu"]), energetics=1 + int(summ["n_steps"]) + max(n_time - 2, 0),
                step=int(summ["n_steps"]), rescale=int(rescales))


def kernel_timer(N: int, rtol: float,
                 atol: float) -> tuple[Callable[..., dict[str, float]], str]:
    """A function that times each kernel of :data:`KERNELS` now, and the state used.

    ``measure(calls=2000, repeat=7)`` calls each kernel ``calls`` times in a compiled
    loop (so no Python call is counted) at one state of mu0 = 0.8, R = 2.5: the output
    one third of the way through a run, and a few BDF steps (the tests' reference BDF,
    tests/bdf_reference.py, step for step the engine's) from there for the Jacobian,
    the difference array, the order and c = h/alpha; it returns the CPU seconds of one
    call, best of ``repeat``. The kernels are segen's own compiled functions, imported,
    not copied; they are compiled here, so that every measurement is of compiled code.
    The benchmark measures them again beside every timed segen run: the speed of a
    shared machine drifts by more than the floor's margin within minutes.
    """
    from numba import njit

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from bdf_reference import BandedBDF
    from segen.cell.model import ShearCell
    from segen.cell.stepper import _jacobian_cb, _rates_cb, _rhs_cb, cell_problem
    from segen.integrate.banded import band_lu_into, band_solve_33
    from segen.integrate.engine import (
        _ALPHA,
        _ERROR_CONST,
        _GAMMA,
        _order_norms,
        _predict_into,
        _update_D,
        change_D,
    )
    from segen.laws.parameters import paper_parameters

    @njit
    def loop_rhs(y, args, out, m):
        for _ in range(m):
            _rhs_cb(y, args, out)

    @njit
    def loop_solve(LU, piv, b, x, m):
        for _ in range(m):
            x[:] = b
            band_solve_33(LU, piv, x)

    @njit
    def loop_jac(y, args, J, m):
        for _ in range(m):
            _jacobian_cb(y, args, J)

    @njit
    def loop_lu(J, c, LU, piv, m):
        for _ in range(m):
            band_lu_into(J, c, 3, 3, LU, piv)

    @njit
    def loop_rates(y, args, out, m):
        for _ in range(m):
            _rates_cb(y, args, out)

    @njit
    def loop_step(D, Dq, order, atol, rtol, v, m):
        dq = np.zeros(Dq.shape[1])
        for _ in range(m):
            _predict_into(D, order, _GAMMA, _ALPHA, atol, rtol, v[0], v[1], v[2])
            _update_D(D, v[4], order)
            _update_D(Dq, dq, order)

    @njit
    def loop_rescale(D, Dq, order, v, m):
        for i in range(m):
            factor = 1.1 if i % 2 == 0 else 1.0 / 1.1
            _order_norms(D, order, _ERROR_CONST, v[2])
            change_D(D, order, factor)
            change_D(Dq, order, factor)

    prm = paper_parameters(0.8, 2.5)
    _, _, ds = segen_run(0.8, 2.5, N, rtol, atol, 1e6)
    i = ds.sizes["time"] // 3
    model = ShearCell(prm, N)
    y = model.join(ds["u"].values[i] / model.u0, ds["phi"].values[i])
    t_i = float(ds["time"].values[i])
    bdf = BandedBDF(model.rhs, t_i, y, 1e9, rtol=rtol, atol=atol, jac=model.jacobian_banded,
                    bandwidth=model.bandwidth)
    for _ in range(12):
        bdf.step()
    order, h = bdf.order, bdf.h_abs
    c = h / _ALPHA[order]
    n = y.size
    args = cell_problem(model).args
    out, rates = np.empty(n), np.empty(8)
    J = np.ascontiguousarray(bdf.J)
    LU, piv = np.zeros((n, 11)), np.zeros(n, dtype=np.int64)
    band_lu_into(J, c, 3, 3, LU, piv)
    b = model.rhs(0.0, bdf.y) * c
    x = np.empty(n)
    D = bdf.D.copy()
    Dq = np.zeros((D.shape[0], 16))  # the budget terms' integrals and |integrals|
    Dq[1] = 1e-3
    v = np.zeros((5, n))
    runs = {
        "rhs": lambda m: loop_rhs(bdf.y, args, out, m),
        "solve": lambda m: loop_solve(LU, piv, b, x, m),
        "jac": lambda m: loop_jac(bdf.y, args, J.copy(), m),
        "lu": lambda m: loop_lu(J, c, LU, piv, m),
        "energetics": lambda m: loop_rates(bdf.y, args, rates, m),
        "step": lambda m: loop_step(D, Dq, order, atol, rtol, v, m),
        "rescale": lambda m: loop_rescale(D, Dq, order, v, m),
    }
    for run in runs.values():
        run(1)  # compile

    def measure(calls: int = 2000, repeat: int = 7) -> dict[str, float]:
        costs = {}
        for name, run in runs.items():
            best = math.inf
            for _ in range(repeat):
                t0 = time.process_time()
                run(calls)
                best = min(best, time.process_time() - t0)
            costs[name] = best / calls
        return costs

    where = (f"mu0 = 0.8, R = 2.5, th = {bdf.t:.3g} (output {i} of {ds.sizes['time']}, then "
             f"12 steps), order {order}, c = h/alpha = {c:.3g}")
    return measure, where


def floor_of(counts: dict[str, int], costs: dict[str, float]) -> float:
    """``sum(count x cost)`` over the kernels [s]."""
    return sum(counts[k] * costs[k] for k in KERNELS)


# --- the benchmark ----------------------------------------------------------------------


def cvode_whole_table(detail: list[Any]) -> dict[str, float]:
    """Print CVODE's whole task run by run beside segen's; the largest differences.

    Per run: CVODE's counters (steps, right-hand sides, Jacobians, LUs, quadrature
    right-hand sides ``nfq``, root-function evaluations ``ngev``), how and when each
    stopped, and the relative differences of the phase time, of the energies at the
    output times both reached and of the eight integrals at the last of them
    (``int_<term>`` of segen's Dataset); and at that time the largest budget residual
    of each, ``|E(t) - E(0) - int sum(sign term)| / sum |int term|`` over the three
    budgets, from its own energies and integrals (``E(0)`` is the same for both).
    """
    from segen.cell.energetics import ENERGIES, RATES
    from segen.energy.table import SHEAR_CELL_BUDGETS as BUDGETS

    def residual(E: dict[str, float], E0: dict[str, float], I: dict[str, float]) -> float:
        worst = 0.0
        for b in BUDGETS.values():
            change = sum(t.sign * I[t.name] for t in b.terms)
            scale = sum(abs(I[t.name]) for t in b.terms)
            worst = max(worst, abs(E[b.energy] - E0[b.energy] - change) / scale)
        return worst

    print(f"\n{'':>10} {'CVODE whole task':-^42} {'stop (th end)':-^27} "
          f"{'relative difference from segen':-^31} {'residual':-^19}")
    print(f"{'mu0':>4} {'R':>5} {'steps':>6} {'nfev':>6} {'njev':>5} {'nlu':>5} {'nfq':>6} "
          f"{'ngev':>6} {'CVODE':>13} {'segen':>13} {'phase':>9} {'energies':>9} "
          f"{'integr':>9} {'CVODE':>9} {'segen':>9}")
    worst = dict(phase=0.0, E=0.0, int=0.0, same_stop=0.0, res=0.0, res_sg=0.0)
    for mu0, R, summ, _, _, _, _, a, ds in detail:
        if not a["ok"]:
            print(f"{mu0:4g} {R:5g} failed: {a['flag_name']}")
            worst.update(phase=math.inf, E=math.inf, int=math.inf)
            continue
        ts = ds["time"].values
        out_t = np.array(a["out_t"])
        common, i_s, i_c = np.intersect1d(ts, out_t, return_indices=True)
        E_s = np.stack([ds[n].values[i_s] for n in ENERGIES], axis=1)
        dE = float(np.max(np.abs(np.array(a["E_out"])[i_c] - E_s) / np.abs(E_s)))
        I_s = np.array([ds[f"int_{n}"].values[i_s[-1]] for n in RATES])
        dI = float(np.max(np.abs(np.array(a["int_out"])[i_c[-1]] - I_s) / np.abs(I_s)))
        p_s, p_c = summ["phase_time"], a["phase_time"]
        dp = (abs(p_c - p_s) / p_s if p_s is not None and p_c is not None
              else (0.0 if p_s is None and p_c is None else math.inf))
        worst["phase"] = max(worst["phase"], dp)
        worst["E"] = max(worst["E"], dE)
        worst["int"] = max(worst["int"], dI)
        worst["same_stop"] += a["status"] == summ["status"]
        E0 = {n: float(ds[n].values[0]) for n in ENERGIES}
        res_c = residual(dict(zip(ENERGIES, a["E_out"][i_c[-1]], strict=True)), E0,
                         dict(zip(RATES, a["int_out"][i_c[-1]], strict=True)))
        res_s = residual({n: float(E_s[-1, j]) for j, n in enumerate(ENERGIES)}, E0,
                         dict(zip(RATES, I_s, strict=True)))
        worst["res"] = max(worst["res"], res_c)
        worst["res_sg"] = max(worst["res_sg"], res_s)
        print(f"{mu0:4g} {R:5g} {a['steps']:6d} {a['nfev']:6d} {a['njev']:5d} {a['nlu']:5d} "
              f"{a['nfq']:6d} {a['ngev']:6d} {a['status']:>6} {a['t_reached']:6.2g} "
              f"{summ['status']:>6} {summ['t_end']:6.2g} {dp:9.1e} {dE:9.1e} {dI:9.1e} "
              f"{res_c:9.1e} {res_s:9.1e}")
    return worst


def cvode_survey(worker: CvodeWorker, settings: list[str], runs: Any, N: int, rtol: float,
                 atol: float, t_end: float, whole: bool = False,
                 quad_errcon: bool = False) -> int:
    """CVODE settings of the worker on every run, once each: which finish, and how
    (the state only, or with ``whole`` the whole task, :meth:`CvodeWorker.solve_whole`)."""
    from segen.cell.steady import steady_state
    from segen.laws.parameters import paper_parameters

    task = ("the whole task" + (" (quadratures in the error test)" if quad_errcon else "")
            if whole else "the state only")
    print(f"CVODE settings (benchmarks/cvode/worker.py, SETTINGS), {task}, {N} cells, rtol = "
          f"{rtol:g}, atol = {atol:g}, at most {worker.info['max_steps']} steps; CPU seconds")
    print(f"{'setting':>16} {'mu0':>4} {'R':>5} {'status':>18} {'time':>7} {'steps':>6} "
          f"{'nfev':>7} {'njev':>6} {'nlu':>6} {'ncfn':>6} {'th reached':>10} {'dEgp':>8}")
    for setting in settings:
        finished = 0
        for mu0, R in runs:
            a = (worker.solve_whole(mu0, R, N, rtol, atol, t_end, setting, quad_errcon)
                 if whole else worker.solve(mu0, R, N, rtol, atol, t_end, setting))
            err = (abs(a["E_gp"] - steady_state(paper_parameters(mu0, R)).E_gp)
                   if a["E_gp"] is not None else math.nan)
            finished += bool(a["ok"])
            print(f"{setting:>16} {mu0:4g} {R:5g} {a['flag_name'][:18]:>18} {a['cpu']:7.3f} "
                  f"{a.get('steps', 0):6d} {a.get('nfev', 0):7d} {a.get('njev', 0):6d} "
                  f"{a.get('nlu', 0):6d} {a.get('ncfn', 0):6d} {a.get('t_reached', 0):10.3g} "
                  f"{err:8.1e}", flush=True)
        print(f"{setting}: {finished} of {len(runs)} runs finished", flush=True)
    return 0


def throughput_table(runs: Any, cells: list[int], rtol: float, atol: float, t_end: float,
                     copies: int) -> None:
    """Runs per second of ``segen.simulate_many`` over all cores, whole calls (wall clock).

    Each batch is ``copies`` copies of the paper runs at one grid, to ``th = t_end``,
    on one worker process per core (forked where safe, else spawned); the time is the
    whole call, the workers' start-up included. Beside it, the same batch in one
    process (``jobs=1``: the runs one after the other in the calling process, as each
    worker makes them), timed the same way, right before.
    """
    import os

    from segen.laws.parameters import paper_parameters
    from segen.study.batch import simulate_many

    jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    prms = [paper_parameters(mu0, R) for mu0, R in runs]
    print(f"\nthroughput: segen.simulate_many, {copies} x {len(prms)} paper runs a batch, "
          f"rtol = {rtol:g}, atol = {atol:g}, to th = {t_end:g}; wall clock of the whole "
          f"call, on {jobs} worker processes (forked where safe, else spawned; start-up "
          "included) and in 1 process")
    print(f"{'cells':>6} {'runs':>5} {'1 process [s]':>13} {'runs/s':>7} "
          f"{f'{jobs} processes [s]':>15} {'runs/s':>7} {'speed-up':>8} {'failed':>6}")
    for n in cells:
        batch = prms * copies
        wall = {}
        failed = 0
        for j in (1, jobs):
            t0 = time.perf_counter()
            res = simulate_many(batch, n_cells=n, rtol=rtol, atol=atol, t_max=t_end, jobs=j)
            wall[j] = time.perf_counter() - t0
            failed = max(failed, sum(r.get("status") == "failed" for r in res))
        print(f"{n:6d} {len(batch):5d} {wall[1]:13.2f} {len(batch) / wall[1]:7.1f} "
              f"{wall[jobs]:15.2f} {len(batch) / wall[jobs]:7.1f} "
              f"{wall[1] / wall[jobs]:8.2f} {failed:6d}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--atol", type=float, default=1e-9)
    ap.add_argument("--t-end", type=float, default=1e6, help="final time th of the baseline")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-lsoda", action="store_true", help="skip the LSODA column")
    ap.add_argument("--no-scipy-numba", action="store_true",
                    help="skip the scipy BDF + numba column")
    ap.add_argument("--cvode-python", type=Path, default=CVODE_PYTHON,
                    help="interpreter of the CVODE environment (default .venv-cvode)")
    ap.add_argument("--cvode-setting", default=CVODE_SETTING,
                    help="CVODE setting of the timed column (worker.py, SETTINGS)")
    ap.add_argument("--cvode-survey", metavar="SETTINGS", default=None,
                    help="run these CVODE settings (comma-separated, or 'all') once on "
                         "every run, print which finish, and stop")
    ap.add_argument("--cvode-survey-task", choices=("state", "whole"), default="state",
                    help="what --cvode-survey runs: the state only or the whole task")
    ap.add_argument("--cvode-quad-errcon", action="store_true",
                    help="the whole task's quadratures in CVODE's error test (default: not)")
    ap.add_argument("--runs", type=int, default=None, help="only the first RUNS paper runs")
    ap.add_argument("--throughput-copies", type=int, default=10,
                    help="copies of the paper runs in each batch of the throughput table "
                         "(0: no throughput table)")
    ap.add_argument("--throughput-cells", default="100,200",
                    help="grids of the throughput table (comma-separated)")
    args = ap.parse_args(argv)

    import os
    import platform

    from segen.cell.steady import steady_state
    from segen.laws.parameters import PAPER_RUNS, paper_parameters

    N, rtol, atol, t_end = args.cells, args.rtol, args.atol, args.t_end
    runs = PAPER_RUNS[: args.runs] if args.runs else PAPER_RUNS
    worker = None
    if args.cvode_python.exists():
        worker = CvodeWorker(args.cvode_python)
    else:
        print(f"no CVODE column: {args.cvode_python} does not exist (`make bench` creates "
              "the environment .venv-cvode from benchmarks/cvode/requirements.txt)")
    if args.cvode_survey:
        if worker is None:
            return 1
        chosen = (worker.info["settings"] if args.cvode_survey == "all"
                  else args.cvode_survey.split(","))
        return cvode_survey(worker, chosen, runs, N, rtol, atol, t_end,
                            args.cvode_survey_task == "whole", args.cvode_quad_errcon)
    load0 = os.getloadavg()[0]
    segen_run(0.8, 2.5, N, rtol, atol, 1.0)  # compile (or load) the kernels once
    d_rhs, d_jac = check_compiled(N)
    if worker is not None:
        warm = worker.solve(0.8, 2.5, N, rtol, atol, 1e-3, args.cvode_setting)  # compile
        if not warm["ok"]:
            raise SystemExit(f"the CVODE worker failed to start: {warm['flag_name']}")
        worker.solve_whole(0.8, 2.5, N, rtol, atol, 1e-3, args.cvode_setting)
    if not args.no_scipy_numba:
        solve_scipy_numba(0.8, 2.5, N, rtol, atol, 1e-3)
    measure_kernels, where = kernel_timer(N, rtol, atol)

    print(f"{len(runs)} paper runs, {N} cells, rtol = {rtol:g}, atol = {atol:g}, graded start "
          f"at rest, to th = {t_end:g} (or 20 T_relax); median of {args.repeat}, each repeat "
          "in rotated order (CPU seconds)")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {load0:.1f}; python {platform.python_version()}")
    print("baseline: solve_ivp(BDF, banded jac_sparsity), numpy right-hand side, "
          "finite-difference Jacobian")
    solvers = ["baseline", "segen"]
    if not args.no_scipy_numba:
        solvers.append("scipy+nb")
        print("scipy+nb: solve_ivp(BDF), numba right-hand side, analytic sparse Jacobian "
              "(benchmarks/cvode/shear_cell.py)")
    if worker is not None:
        solvers += ["CVODE", "CVODE-w"]
        i = worker.info
        print(f"CVODE: SUNDIALS {i['sundials']} CVODE (sundials4py {i['sundials4py']}, python "
              f"{i['python']}, numba {i['numba']}), BDF, banded direct solver, the same numba "
              f"right-hand side and analytic banded Jacobian; setting {args.cvode_setting!r}; "
              "the state only, to th end")
        print("CVODE-w: the same CVODE on segen's whole task: the 8 budget terms as CVODES "
              "quadratures (" + ("in" if args.cvode_quad_errcon else "not in")
              + " the error test), energies, terms and integrals at segen's output times, "
              "the phase time by CVODE's root finding, segen's steady stop (CV_ONE_STEP)")
    print("segen: segen.cell.simulation.simulate with the energetics; floor: segen's kernel "
          "calls times their cost (below)")
    print(f"checks: compiled right-hand side = numpy baseline to {d_rhs:.1e} (relative); "
          f"analytic Jacobian = central differences to {d_jac:.1e} (bound 1e-5)")

    cols = ["baseline", "scipy+nb", "CVODE", "CVODE-w"]
    shown = [c for c in cols if c in solvers]
    head = ("".join(f" {c:>9}" for c in shown) + f" {'segen':>8} {'floor':>8}"
            + "".join(f" {c[:8] + '/sg':>11}" for c in shown) + f" {'sg/floor':>8}"
            + ("" if args.no_lsoda else f" {'LSODA':>7}"))
    print(f"\n{'mu0':>4} {'R':>5}" + head)
    ok = True
    ratio: dict[str, list[float]] = {c: [] for c in shown + ["floor"]}
    total: dict[str, float] = {c: 0.0 for c in solvers + ["floor"]}
    worst: dict[str, float] = {c: 0.0 for c in solvers}
    detail = []
    all_costs: list[dict[str, float]] = []  # the kernels' costs of each run's floor
    for mu0, R in runs:
        exact = steady_state(paper_parameters(mu0, R)).E_gp
        t_run = baseline_end(mu0, R, t_end)
        times: dict[str, list[float]] = {c: [] for c in solvers}
        last: dict[str, Any] = {}
        run_costs: list[dict[str, float]] = []
        for rep in range(args.repeat):
            r = rep % len(solvers)
            for solver in solvers[r:] + solvers[:r]:
                if solver == "baseline":
                    w, last[solver] = solve_baseline(mu0, R, N, rtol, atol, t_end)
                elif solver == "segen":
                    # the kernels' costs now, beside the run that the floor prices
                    run_costs.append(measure_kernels())
                    w, summ, ds = segen_run(mu0, R, N, rtol, atol, t_run)
                    last[solver] = (summ, ds)
                elif solver == "scipy+nb":
                    w, last[solver] = solve_scipy_numba(mu0, R, N, rtol, atol, t_end)
                elif solver == "CVODE-w":
                    assert worker is not None
                    a = worker.solve_whole(mu0, R, N, rtol, atol, t_end, args.cvode_setting,
                                           args.cvode_quad_errcon)
                    last[solver] = a
                    w = a["cpu"] if a["ok"] else math.nan
                else:
                    assert worker is not None
                    a = worker.solve(mu0, R, N, rtol, atol, t_end, args.cvode_setting)
                    last[solver] = a
                    w = a["cpu"] if a["ok"] else math.nan
                times[solver].append(w)
        med = {c: statistics.median(v) for c, v in times.items()}
        summ, ds = last["segen"]
        counts = segen_counts(summ, ds, segen_rescales(mu0, R, N, rtol, atol, t_run,
                                                       int(summ["n_steps"])))
        costs = {k: statistics.median(c[k] for c in run_costs) for k in KERNELS}
        all_costs.append(costs)
        med["floor"] = floor_of(counts, costs)
        err = {"baseline": abs(baseline_egp(last["baseline"].y[:, -1]) - exact),
               "segen": abs(summ["E_gp"] - exact)}
        if "scipy+nb" in last:
            err["scipy+nb"] = abs(baseline_egp(last["scipy+nb"].y[:, -1]) - exact)
        for cv_name in ("CVODE", "CVODE-w"):
            if cv_name in last:
                a = last[cv_name]
                err[cv_name] = abs(a["E_gp"] - exact) if a["ok"] else math.inf
        for c in solvers + ["floor"]:
            total[c] += med[c]
        for c in solvers:
            worst[c] = max(worst[c], err[c])
        for c in shown:
            ratio[c].append(med[c] / med["segen"])
        ratio["floor"].append(med["segen"] / med["floor"])
        line = (f"{mu0:4g} {R:5g}" + "".join(f" {med[c]:9.3f}" for c in shown)
                + f" {med['segen']:8.4f} {med['floor']:8.4f}"
                + "".join(f" {med[c] / med['segen']:11.1f}" for c in shown)
                + f" {med['segen'] / med['floor']:8.2f}")
        if not args.no_lsoda:
            line += f" {solve_baseline(mu0, R, N, rtol, atol, t_end, method='LSODA')[0]:7.3f}"
        print(line, flush=True)
        detail.append((mu0, R, summ, counts, last.get("CVODE"), err,
                       last["baseline"].nfev, last.get("CVODE-w"), ds))

    print(f"\nsegen's kernels at {N} cells, {where}; best of 7 x 2000 calls in a compiled "
          f"loop, measured before each of a run's {args.repeat} segen repeats; a run's floor "
          "takes the median of its measurements; here the median (and range) over the runs:")
    for name, desc in KERNELS.items():
        v = [c[name] * 1e6 for c in all_costs]
        print(f"  {name:>10} {statistics.median(v):6.2f} us ({min(v):6.2f} - {max(v):6.2f})  "
              f"{desc}")

    print(f"\n{'':>10} {'segen':-^44} {'CVODE':-^37} {'|E_gp - exact|':-^38}")
    cv_cols = f" {'steps':>6} {'nfev':>6} {'njev':>5} {'nlu':>5} {'ncfn':>5} {'netf':>5}"
    print(f"{'mu0':>4} {'R':>5} {'steps':>6} {'nfev':>6} {'njev':>5} {'nlu':>5} "
          f"{'energ':>6} {'th end':>8}" + cv_cols
          + "".join(f" {c:>9}" for c in solvers) + f" {'res gp':>8} {'nfev base':>9}")
    for mu0, R, summ, counts, a, err, nfev_b, _, _ in detail:
        line = (f"{mu0:4g} {R:5g} {summ['n_steps']:6d} {summ['nfev']:6d} {summ['njev']:5d} "
                f"{summ['nlu']:5d} {counts['energetics']:6d} {summ['t_end']:8.2e}")
        if a is not None and a.get("steps") is not None:
            line += "".join(f" {a[k]:{w}d}" for k, w in (("steps", 6), ("nfev", 6), ("njev", 5),
                                                          ("nlu", 5), ("ncfn", 5), ("netf", 5)))
        else:
            line += f" {'':>37}"
        line += "".join(f" {err[c]:9.1e}" for c in solvers)
        line += f" {abs(summ['budget_residual_gp']):8.1e} {nfev_b:9d}"
        print(line)

    whole = [d for d in detail if d[7] is not None]
    agree = cvode_whole_table(whole) if whole else {}

    def spread(v: list[float]) -> str:
        return f"{statistics.median(v):.2f} (min {min(v):.2f}, max {max(v):.2f})"

    print("\ntotals [s]: " + ", ".join(f"{c} {total[c]:.2f}" for c in solvers + ["floor"]))
    for c in shown:
        print(f"median per-run ratio {c}/segen: {spread(ratio[c])}")
    print(f"median per-run ratio segen/floor: {spread(ratio['floor'])} -- segen is "
          f"{total['segen'] / total['floor']:.2f} times its kernel floor over the {len(runs)} "
          "runs")
    print("largest |E_gp - exact|: " + ", ".join(f"{c} {worst[c]:.1e}" for c in solvers)
          + " (bound 1e-4)")
    if agree:
        print(f"CVODE whole task against segen over the {len(whole)} runs, largest relative "
              f"differences: phase time {agree['phase']:.1e}, energies at the common output "
              f"times {agree['E']:.1e}, integrals of the 8 terms at the last common output "
              f"time {agree['int']:.1e}; the same stop (steady or t_max) in "
              f"{int(agree['same_stop'])} of {len(whole)} runs; largest budget residual at "
              f"that time: CVODE {agree['res']:.1e}, segen {agree['res_sg']:.1e}")
    if worker is not None:
        worker.close()
    if args.throughput_copies > 0:
        throughput_table(runs, [int(c) for c in args.throughput_cells.split(",")], rtol, atol,
                         t_end, args.throughput_copies)
    print(f"load average at the end {os.getloadavg()[0]:.1f} (start {load0:.1f})")
    ok = all(v <= 1e-4 for v in worst.values()) and d_jac <= 1e-5 and d_rhs <= 1e-12
    if not ok:
        print("FAILED: a steady E_gp is more than 1e-4 from the exact value (or a run "
              "failed), or a compiled kernel check failed", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
