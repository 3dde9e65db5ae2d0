"""Mechanical-energy budgets of the shear cell (paper sections 3 and 4.2).

Every term is built from :meth:`segen.model.ShearCell.face_quantities`, the same face
stresses and fluxes the right-hand side differentiates, so the discrete identities

    dE_gp/dth = Psi_gps - Psi_gpd
    dE_k/dth  = Sigma_k - Psi_mu                      (mixture)
    dE_ks/dth = Sigma_ks - Psi_mus + Psi_ks - Psi_kd  (small-grain species)

hold to round-off at any state (MODEL.md section 5). Energies are per unit area in
units of ``rho Phi g h^2``, rates in ``rho Phi g h u0`` (time ``h/u0``).

Discrete forms: energies are sums over cells; ``Psi_gps``, ``Psi_gpd`` and the
exchange terms ``Psi_ks``, ``Psi_kd`` are sums over interior faces (wall faces carry
zero total flux); ``Sigma_k`` uses the wall velocity and wall stress; ``Psi_mu`` sums
``tau du`` over all N + 1 faces, the wall faces using the wall velocity across a
half cell.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .model import ShearCell, _stress_flux_kernel
from .numbers import froude, stress_number

__all__ = ["ENERGIES", "RATES", "energies", "energy_change", "rates", "rate_vector", "ATTRS"]

FloatArray = NDArray[np.float64]

#: Energy names, in the order of :func:`energies`.
ENERGIES = ("E_gp", "E_k", "E_ks")
#: Budget-term names, in the order of :func:`rate_vector`.
RATES = ("Psi_gps", "Psi_gpd", "Sigma_k", "Psi_mu", "Psi_ks", "Psi_kd", "Sigma_ks", "Psi_mus")

#: CF-style metadata of every energetics variable (nondimensional).
ATTRS: dict[str, dict[str, str]] = {
    "E_gp": {"long_name": "gravitational potential energy of the small grains",
             "symbol": "E_gp^(s)", "units": "1", "scale": "rho Phi g h^2"},
    "E_k": {"long_name": "kinetic energy of the mixture", "symbol": "E_k",
            "units": "1", "scale": "rho Phi g h^2"},
    "E_ks": {"long_name": "kinetic energy of the small-grain species", "symbol": "E_k^(s)",
             "units": "1", "scale": "rho Phi g h^2"},
    "Psi_gps": {"long_name": "GPE change by segregation", "symbol": "Psi_gps",
                "units": "1", "scale": "rho Phi g h u0"},
    "Psi_gpd": {"long_name": "GPE change by diffusion (enters with a minus sign)",
                "symbol": "Psi_gpd", "units": "1", "scale": "rho Phi g h u0"},
    "Sigma_k": {"long_name": "KE production by the plate", "symbol": "Sigma_k",
                "units": "1", "scale": "rho Phi g h u0"},
    "Psi_mu": {"long_name": "KE dissipation by friction", "symbol": "Psi_mu",
               "units": "1", "scale": "rho Phi g h u0"},
    "Psi_ks": {"long_name": "species KE exchange by segregation", "symbol": "Psi_ks^(s)",
               "units": "1", "scale": "rho Phi g h u0"},
    "Psi_kd": {"long_name": "species KE exchange by diffusion (enters with a minus sign)",
               "symbol": "Psi_kd^(s)", "units": "1", "scale": "rho Phi g h u0"},
    "Sigma_ks": {"long_name": "species KE production by the plate", "symbol": "Sigma_k^(s)",
                 "units": "1", "scale": "rho Phi g h u0"},
    "Psi_mus": {"long_name": "species KE dissipation by friction", "symbol": "Psi_mu^(s)",
                "units": "1", "scale": "rho Phi g h u0"},
    "dE_gp_dt": {"long_name": "rate of change of the GPE", "symbol": "dE_gp/dth",
                 "units": "1", "scale": "rho Phi g h u0"},
    "dE_k_dt": {"long_name": "rate of change of the mixture KE", "symbol": "dE_k/dth",
                "units": "1", "scale": "rho Phi g h u0"},
    "dE_ks_dt": {"long_name": "rate of change of the species KE", "symbol": "dE_k^(s)/dth",
                 "units": "1", "scale": "rho Phi g h u0"},
}


def energies(model: ShearCell, y: FloatArray) -> FloatArray:
    """``[E_gp, E_k, E_ks]`` of a state (or of states along the first axis) [1].

    ``E_gp = int phi zh dzh``, ``E_k = (Fr^2/2) int uh^2 dzh``,
    ``E_ks = (Fr^2/2) int phi uh^2 dzh`` (paper eqs. ``n_dgpe_dt``, ``n_dke_dt``;
    mixture KE as in MODEL.md section 5).
    """
    uh, phi = model.split(y)
    N = model.n_cells
    zh = model.grid.centres / model.depth
    k = 0.5 * froude(model.parameters) ** 2 / N
    return np.stack(
        [np.sum(phi * zh, axis=-1) / N, k * np.sum(uh * uh, axis=-1),
         k * np.sum(phi * uh * uh, axis=-1)],
        axis=-1,
    )


def energy_change(model: ShearCell, y: FloatArray, y0: FloatArray) -> FloatArray:
    """``energies(y) - energies(y0)`` without cancellation [1].

    Formed from the differences of the fields (``E_gp`` is linear in phi,
    ``uh^2 - uh0^2 = (uh - uh0)(uh + uh0)``), so a small change of a large energy
    keeps its relative accuracy; the budget residuals use it.
    """
    uh, phi = model.split(y)
    uh0, phi0 = model.split(np.asarray(y0))
    dphi, duh, su = phi - phi0, uh - uh0, uh + uh0
    N = model.n_cells
    zh = model.grid.centres / model.depth
    k = 0.5 * froude(model.parameters) ** 2 / N
    return np.stack(
        [np.sum(dphi * zh, axis=-1) / N, k * np.sum(duh * su, axis=-1),
         k * np.sum(dphi * uh * uh + phi0 * duh * su, axis=-1)],
        axis=-1,
    )


def rate_vector(model: ShearCell, y: FloatArray) -> FloatArray:
    """The budget terms of :data:`RATES` at one state, as an array [1].

    Notes
    -----
    With ``dzh = 1/N``, the upward fluxes ``J_s = -f phi (1 - phi)`` and
    ``J_d = -D dphi/dz`` of ``model.face_quantities(y)``, ``Fr`` and ``Pi`` of
    :mod:`segen.numbers`, interior faces ``k = 1 .. N-1``:

    * ``Psi_gps = sum_k (J_s)_k / u0 dzh``
    * ``Psi_gpd = -sum_k (J_d)_k / u0 dzh``
    * ``Sigma_k = Pi uh_wall tau_N / p0``; ``Psi_mu = Pi sum_{k=0}^{N} tau_k du_k / (p0 u0)``
    * ``Psi_ks = Fr^2 sum_k (J_s)_k / u0 Delta(uh^2/2)_k``
    * ``Psi_kd = -Fr^2 sum_k (J_d)_k / u0 Delta(uh^2/2)_k``
    * ``Sigma_ks = Pi phi_{N-1} uh_wall tau_N / p0``;
      ``Psi_mus = Pi sum_k tau_k Delta(phi uh)_k / p0``
    """
    prm = model.parameters
    return np.asarray(_rate_kernel(np.asarray(y, dtype=np.float64), model.kernel_inputs,
                                   froude(prm) ** 2, stress_number(prm), prm.cell.p0))


@njit(cache=True)
def _rate_kernel(y, k_in, Fr2, Pi, p0):
    """The terms of :func:`rate_vector` from the model's own face stresses and fluxes.

    The fluxes ``J`` are positive upward (:class:`segen.model.FaceQuantities`).
    """
    M = y.size // 2 + 1
    tau, du, seg, dif = np.empty(M), np.empty(M), np.empty(M), np.empty(M)
    _stress_flux_kernel(y, k_in, tau, du, seg, dif)
    u0 = k_in.u0
    N = y.size // 2
    uh_top = y[2 * N - 2]
    u_wall = uh_top + du[N] / u0
    psi_gps = psi_gpd = psi_ks = psi_kd = psi_mu = psi_mus = 0.0
    for k in range(1, N):  # interior faces: cells k - 1 (below) and k (above)
        ul, ur = y[2 * k - 2], y[2 * k]
        dke = 0.5 * (ur * ur - ul * ul)
        psi_gps += seg[k] / u0
        psi_gpd -= dif[k] / u0
        psi_ks += seg[k] / u0 * dke
        psi_kd -= dif[k] / u0 * dke
    for k in range(N + 1):  # all faces
        if k == 0:
            dphiu = y[1] * y[0]
        elif k == N:
            dphiu = y[2 * N - 1] * (u_wall - uh_top)
        else:
            dphiu = y[2 * k + 1] * y[2 * k] - y[2 * k - 1] * y[2 * k - 2]
        psi_mu += tau[k] / p0 * du[k] / u0
        psi_mus += tau[k] / p0 * dphiu
    res = np.empty(8)
    res[0] = psi_gps / N
    res[1] = psi_gpd / N
    res[2] = Pi * u_wall * tau[N] / p0
    res[3] = Pi * psi_mu
    res[4] = Fr2 * psi_ks
    res[5] = Fr2 * psi_kd
    res[6] = Pi * y[2 * N - 1] * u_wall * tau[N] / p0
    res[7] = Pi * psi_mus
    return res


def rates(model: ShearCell, y: FloatArray) -> dict[str, float]:
    """Budget terms and the three rates of change at one state, by name [1]."""
    v = rate_vector(model, y)
    out = dict(zip(RATES, (float(x) for x in v), strict=True))
    out["dE_gp_dt"] = out["Psi_gps"] - out["Psi_gpd"]
    out["dE_k_dt"] = out["Sigma_k"] - out["Psi_mu"]
    out["dE_ks_dt"] = out["Sigma_ks"] - out["Psi_mus"] + out["Psi_ks"] - out["Psi_kd"]
    return out
