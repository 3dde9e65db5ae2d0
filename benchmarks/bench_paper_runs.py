"""Wall time of the 18 paper runs at 200 cells: segen against a plain scipy solver.

Both solve the same equations (the same constitutive laws, the same start-from-rest
regularisation of the stress) to the same final time, at the same tolerances:

* plain:  ``scipy.integrate.solve_ivp(method="BDF")`` with a numpy right-hand side
          written from the public vectorised laws and a finite-difference Jacobian
          with the banded sparsity pattern;
* model:  :func:`segen.solver.integrate` with scipy's BDF on
          :class:`segen.model.ShearCell` (compiled face kernel, analytic sparse Jacobian);
* segen:  the same with :class:`segen.bdf.BandedBDF` (scipy's BDF algorithm with
          compiled banded linear algebra), segen's default.

Neither of the last two includes the energetics quadrature or the Dataset.

Each is timed ``--repeat`` times per run and the median kept; per-run ratios and the
totals are printed side by side, with the largest difference of the final E_gp as a
check that both computed the same thing. Run: ``python benchmarks/bench_paper_runs.py``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from segen.energetics import energies
from segen.model import ShearCell
from segen.parameters import PAPER_RUNS, paper_parameters
from segen.rheology import bidisperse_friction, friction, inertial_number
from segen.segregation import DIFFUSIVITIES, SEGREGATION_VELOCITIES, mean_diameter
from segen.solver import integrate


def plain_rhs(model: ShearCell):
    """A straightforward numpy right-hand side of the same discretisation."""
    prm = model.parameters
    m, rh = prm.material, prm.rheology
    N, dz, u0 = model.n_cells, model.grid.dz, model.u0
    p = model.pressure
    spacing = np.full(N + 1, dz)
    spacing[0] = spacing[-1] = 0.5 * dz
    vlaw = SEGREGATION_VELOCITIES[prm.closures.segregation_velocity]
    dlaw = DIFFUSIVITIES[prm.closures.diffusivity]
    i_reg = model.stress_regularisation

    def rhs(t, y):
        uh, phi = y[0::2], y[1::2]
        du = np.empty(N + 1)
        du[0], du[1:-1], du[-1] = uh[0], np.diff(uh), 1.0 - uh[-1]
        gd = du * u0 / spacing
        phif = np.empty(N + 1)
        phif[0], phif[1:-1], phif[-1] = phi[0], 0.5 * (phi[1:] + phi[:-1]), phi[-1]
        dphi = np.zeros(N + 1)
        dphi[1:-1] = np.diff(phi) / dz
        inert = inertial_number(gd, mean_diameter(phif, m.d_large, m.size_ratio), p,
                                m.grain_density)
        ie = np.sqrt(inert**2 + i_reg**2)
        tau = bidisperse_friction(friction(ie, rh), phif, m.chi_mu) * p * np.sign(gd) * inert / ie
        flux = vlaw(gd, phif, p, prm)[0] * phif * (1 - phif) + dlaw(gd, phif, p, prm)[0] * dphi
        flux[0] = flux[-1] = 0.0
        out = np.empty_like(y)
        out[0::2] = model.a_u * np.diff(tau) / dz
        out[1::2] = model.a_phi * np.diff(flux) / dz
        return out

    return rhs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--t-end", type=float, default=1e6, help="final time th of every run")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    atol = args.rtol * 1e-2
    print(f"18 paper runs, {args.cells} cells, BDF rtol = {args.rtol:g}, atol = {atol:g}, "
          f"th = 0 .. {args.t_end:g}, median of {args.repeat} (wall seconds)")
    print(f"{'mu0':>5} {'R':>5} {'plain [s]':>10} {'model [s]':>10} {'segen [s]':>10} "
          f"{'ratio':>7} {'nfev plain':>11} {'nfev segen':>11} {'|dE_gp|':>9}")
    tp_all, tm_all, ts_all, ratios, worst = 0.0, 0.0, 0.0, [], 0.0
    model0 = ShearCell(paper_parameters(), args.cells)  # compile the kernels once
    integrate(model0.rhs, model0.initial_state(), t_max=1.0, method="BandedBDF",
              jac_banded=model0.jacobian_banded, bandwidth=model0.bandwidth)
    for mu0, R in PAPER_RUNS:
        model = ShearCell(paper_parameters(mu0, R), args.cells)
        y0 = model.initial_state()
        rhs = plain_rhs(model)
        tp, tm, ts = [], [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            a = solve_ivp(rhs, (0.0, args.t_end), y0, method="BDF", rtol=args.rtol, atol=atol,
                          jac_sparsity=model.jacobian_sparsity())
            tp.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            integrate(model.rhs, y0, t_max=args.t_end, rtol=args.rtol, atol=atol,
                      method="BDF", jac=model.jacobian)
            tm.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            b = integrate(model.rhs, y0, t_max=args.t_end, rtol=args.rtol, atol=atol,
                          method="BandedBDF", jac_banded=model.jacobian_banded,
                          bandwidth=model.bandwidth)
            ts.append(time.perf_counter() - t0)
        if not a.success:
            raise SystemExit(f"plain solver failed for mu0 = {mu0}, R = {R}: {a.message}")
        dE = abs(float(energies(model, a.y[:, -1])[0] - energies(model, b.y[-1])[0]))
        worst = max(worst, dE)
        mp, mm, ms = statistics.median(tp), statistics.median(tm), statistics.median(ts)
        tp_all, tm_all, ts_all = tp_all + mp, tm_all + mm, ts_all + ms
        ratios.append(mp / ms)
        print(f"{mu0:5g} {R:5g} {mp:10.3f} {mm:10.3f} {ms:10.3f} {mp / ms:7.2f} {a.nfev:11d} "
              f"{b.nfev:11d} {dE:9.1e}")
    print(f"{'total':>11} {tp_all:10.2f} {tm_all:10.2f} {ts_all:10.2f} {tp_all / ts_all:7.2f}"
          f"   median plain/segen ratio {statistics.median(ratios):.2f}; "
          f"largest |dE_gp| {worst:.1e}")


if __name__ == "__main__":
    main()
