"""Mechanical-energy budgets of the shear cell (paper sections 3 and 4.2).

Every term is built from :meth:`segen.cell.model.ShearCell.face_quantities`, the same face
stresses and fluxes the right-hand side differentiates, so the discrete identities of
the budget table :data:`segen.energy.table.SHEAR_CELL_BUDGETS`

    dE_gp/dth = Psi_gps - Psi_gpd
    dE_k/dth  = Sigma_k - Psi_mu                      (mixture)
    dE_ks/dth = Sigma_ks + Psi_ks - Psi_kd - Psi_mus  (small-grain species)

hold to round-off at any state (``docs/model.md``, "Energetics"). Energies are per
unit area in units of ``rho Phi g h^2``, rates in ``rho Phi g h u0`` (time ``h/u0``).
The rates of change, residuals and Dataset variables are derived from that table by
name; the fluxes are positive upward.

Discrete forms: energies are sums over cells; ``Psi_gps``, ``Psi_gpd`` and the
exchange terms ``Psi_ks``, ``Psi_kd`` are sums over interior faces (wall faces carry
zero total flux); ``Sigma_k`` uses the wall velocity and wall stress; ``Psi_mu`` sums
``tau du`` over all N + 1 faces, the wall faces using the wall velocity across a
half cell.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from segen.cell.model import ShearCell, _stress_flux_kernel
from segen.core.jit import jit
from segen.energy.table import SHEAR_CELL_BUDGETS

__all__ = [
    "ENERGIES", "RATES", "BudgetTerms", "energies", "energy_change", "rates",
    "rate_vector", "budget_terms", "ATTRS",
]

FloatArray = NDArray[np.float64]


class BudgetTerms(NamedTuple):
    """The budget terms at one state, as :func:`_rate_kernel` computes them [1].

    Rates in units of ``rho Phi g h u0`` (time ``h/u0``); how each enters its budget is
    :data:`~segen.energy.table.SHEAR_CELL_BUDGETS`.
    """

    Psi_gps: float
    Psi_gpd: float
    Sigma_k: float
    Psi_mu: float
    Psi_ks: float
    Psi_kd: float
    Sigma_ks: float
    Psi_mus: float


#: Energy names, in the order of :func:`energies`.
ENERGIES = tuple(b.energy for b in SHEAR_CELL_BUDGETS.values())
#: Budget-term names, in the order of :func:`rate_vector` (the fields of BudgetTerms).
RATES: tuple[str, ...] = BudgetTerms._fields

_ENERGY_SCALE, _RATE_SCALE = "rho Phi g h^2", "rho Phi g h u0"


def _attrs() -> dict[str, dict[str, str]]:
    """CF-style metadata of every energetics variable, from the budget table."""
    out: dict[str, dict[str, str]] = {}
    for b in SHEAR_CELL_BUDGETS.values():
        out[b.energy] = {"long_name": b.long_name, "units": "1", "scale": _ENERGY_SCALE}
        out[b.rate] = {"long_name": f"rate of change of the {b.long_name}", "units": "1",
                       "scale": _RATE_SCALE}
        for t in b.terms:
            out[t.name] = {"long_name": t.long_name, "units": "1", "scale": _RATE_SCALE}
    return out


#: CF-style metadata of every energetics variable (nondimensional).
ATTRS: dict[str, dict[str, str]] = _attrs()


def energies(model: ShearCell, y: FloatArray) -> FloatArray:
    """``[E_gp, E_k, E_ks]`` of a state (or of states along the first axis) [1].

    ``E_gp = int phi zh dzh``, ``E_k = (Fr^2/2) int uh^2 dzh``,
    ``E_ks = (Fr^2/2) int phi uh^2 dzh`` (paper eqs. ``n_dgpe_dt``, ``n_dke_dt``;
    mixture KE as in ``docs/model.md``, section 6). The change from the state at rest
    with no small grains (``y0 = 0``, where every energy is zero) by
    :func:`energy_change`.
    """
    y = np.asarray(y, dtype=np.float64)
    return energy_change(model, y, np.zeros(y.shape[-1]))


def energy_change(model: ShearCell, y: FloatArray, y0: FloatArray) -> FloatArray:
    """``energies(y) - energies(y0)`` without cancellation [1].

    Formed from the differences of the fields (``E_gp`` is linear in phi,
    ``uh^2 - uh0^2 = (uh - uh0)(uh + uh0)``), so a small change of a large energy
    keeps its relative accuracy; the budget residuals use it. ``y`` is one state (n,)
    or states along the first axis (k, n); ``y0`` one state or one per row of ``y``.
    Summed cell by cell in compiled code (:func:`_energy_change_kernel`): the array
    expressions it replaced made a dozen temporaries the size of a run's record.
    """
    y = np.asarray(y, dtype=np.float64)
    rows = y.reshape(-1, y.shape[-1])
    rows0 = np.asarray(y0, dtype=np.float64).reshape(-1, y.shape[-1])
    if rows0.shape[0] not in (1, rows.shape[0]):
        raise ValueError(f"y0 {np.shape(y0)} is neither one state nor one per state of "
                         f"y {y.shape}")
    zh = model.grid.centres / model.depth
    k = 0.5 * model.reference.froude ** 2 / model.n_cells
    out = np.empty((rows.shape[0], 3))
    _energy_change_kernel(rows, rows0, zh, k, out)
    return out.reshape(y.shape[:-1] + (3,))


@jit
def _energy_change_kernel(y, y0, zh, k, out):
    """The rows of :func:`energy_change` into ``out`` (rows, 3) [1].

    Row r: ``dE_gp = sum_j (phi - phi0)_j zh_j / N``, ``dE_k = k sum_j (uh - uh0)_j
    (uh + uh0)_j``, ``dE_ks = k sum_j [(phi - phi0) uh^2 + phi0 (uh - uh0)(uh + uh0)]_j``
    with ``k = Fr^2 / (2 N)``; the state interleaves ``uh`` (even) and ``phi`` (odd).
    ``y0`` has one row for all, or one per row of ``y``.
    """
    N = y.shape[1] // 2
    for r in range(y.shape[0]):
        r0 = r if y0.shape[0] > 1 else 0
        gp = ke = ks = 0.0
        for j in range(N):
            uh, phi = y[r, 2 * j], y[r, 2 * j + 1]
            uh0, phi0 = y0[r0, 2 * j], y0[r0, 2 * j + 1]
            dphi, duh, su = phi - phi0, uh - uh0, uh + uh0
            gp += dphi * zh[j]
            ke += duh * su
            ks += dphi * uh * uh + phi0 * duh * su
        out[r, 0] = gp / N
        out[r, 1] = k * ke
        out[r, 2] = k * ks


def rate_vector(model: ShearCell, y: FloatArray) -> FloatArray:
    """The budget terms of :data:`RATES` at one state, as an array [1].

    Notes
    -----
    With ``dzh = 1/N``, the upward fluxes ``J_s = -f phi (1 - phi)`` and
    ``J_d = -D dphi/dz`` of ``model.face_quantities(y)``, ``Fr`` and ``Pi`` of the
    model's :class:`~segen.laws.numbers.ReferenceState`, interior faces ``k = 1 .. N-1``:

    * ``Psi_gps = sum_k (J_s)_k / u0 dzh``
    * ``Psi_gpd = -sum_k (J_d)_k / u0 dzh``
    * ``Sigma_k = Pi uh_wall tau_N / p0``; ``Psi_mu = Pi sum_{k=0}^{N} tau_k du_k / (p0 u0)``
    * ``Psi_ks = Fr^2 sum_k (J_s)_k / u0 Delta(uh^2/2)_k``
    * ``Psi_kd = -Fr^2 sum_k (J_d)_k / u0 Delta(uh^2/2)_k``
    * ``Sigma_ks = Pi phi_{N-1} uh_wall tau_N / p0``;
      ``Psi_mus = Pi sum_k tau_k Delta(phi uh)_k / p0``
    """
    ref = model.reference
    return _rate_array_kernel(np.asarray(y, dtype=np.float64), model.kernel_inputs,
                              ref.froude ** 2, ref.stress_number, ref.pressure)


def budget_terms(model: ShearCell, y: FloatArray) -> BudgetTerms:
    """The budget terms at one state, by name [1] (see :func:`rate_vector`)."""
    ref = model.reference
    return _rate_kernel(np.asarray(y, dtype=np.float64), model.kernel_inputs,
                        ref.froude ** 2, ref.stress_number, ref.pressure)


@jit
def _rate_kernel(y, k_in, Fr2, Pi, p0):
    """The terms of :func:`rate_vector` from the model's own face stresses and fluxes.

    The fluxes ``J`` are positive upward (:class:`segen.cell.model.FaceQuantities`).
    """
    M = y.size // 2 + 1
    return _rate_kernel_into(y, k_in, Fr2, Pi, p0, np.empty(M), np.empty(M), np.empty(M),
                             np.empty(M))


@jit
def _rate_kernel_into(y, k_in, Fr2, Pi, p0, tau, du, seg, dif):
    """:func:`_rate_kernel` with the face arrays (N + 1 each) given as work space.

    The compiled run loop (:mod:`segen.cell.stepper`) evaluates the terms three times a
    step and passes the same arrays every time instead of allocating them anew.
    """
    _stress_flux_kernel(y, k_in, tau, du, seg, dif)
    u0 = k_in.u0
    N = y.size // 2
    uh_top = y[2 * N - 2]
    u_wall = uh_top + du[N] / u0
    # The sums are accumulated first and scaled once: dividing every face's term by
    # u0 or p0 made the divisions (seven a face) the bulk of the loops' cost.
    s_gps = s_gpd = s_ks = s_kd = s_mu = s_mus = 0.0
    for k in range(1, N):  # interior faces: cells k - 1 (below) and k (above)
        ul, ur = y[2 * k - 2], y[2 * k]
        dke = 0.5 * (ur * ur - ul * ul)
        s_gps += seg[k]
        s_gpd += dif[k]
        s_ks += seg[k] * dke
        s_kd += dif[k] * dke
    for k in range(N + 1):  # all faces
        if k == 0:
            dphiu = y[1] * y[0]
        elif k == N:
            dphiu = y[2 * N - 1] * (u_wall - uh_top)
        else:
            dphiu = y[2 * k + 1] * y[2 * k] - y[2 * k - 1] * y[2 * k - 2]
        s_mu += tau[k] * du[k]
        s_mus += tau[k] * dphiu
    return BudgetTerms(
        Psi_gps=s_gps / (u0 * N),
        Psi_gpd=-s_gpd / (u0 * N),
        Sigma_k=Pi * u_wall * tau[N] / p0,
        Psi_mu=Pi * s_mu / (p0 * u0),
        Psi_ks=Fr2 * s_ks / u0,
        Psi_kd=-Fr2 * s_kd / u0,
        Sigma_ks=Pi * y[2 * N - 1] * u_wall * tau[N] / p0,
        Psi_mus=Pi * s_mus / p0,
    )


@jit
def _rate_array_kernel(y, k_in, Fr2, Pi, p0):
    """:func:`_rate_kernel` as an array in the order of :data:`RATES`.

    The array is filled in compiled code: the integrator calls this at every step,
    and building a named tuple in Python first costs a few microseconds a call.
    """
    terms = _rate_kernel(y, k_in, Fr2, Pi, p0)
    out = np.empty(len(terms))
    for i, value in enumerate(terms):
        out[i] = value
    return out


def rates(model: ShearCell, y: FloatArray) -> dict[str, float]:
    """Budget terms and the rates of change ``dE_*_dt`` at one state, by name [1].

    Each rate is the signed sum of its budget's terms
    (:data:`~segen.energy.table.SHEAR_CELL_BUDGETS`).
    """
    out = {k: float(v) for k, v in budget_terms(model, y)._asdict().items()}
    for b in SHEAR_CELL_BUDGETS.values():
        out[b.rate] = float(b.rate_of(out))  # type: ignore[arg-type]
    return out
