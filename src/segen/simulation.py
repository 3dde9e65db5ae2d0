"""Run the shear cell from rest to steady state and collect its energetics.

:func:`simulate` is the one entry point: it builds a :class:`~segen.model.ShearCell`,
integrates it with :func:`segen.solver.integrate` (analytic banded Jacobian), and
returns an ``xarray.Dataset`` holding the fields, the budget terms, their
quadratures, the budget residuals, the phase analysis and a summary. A result
always comes from time integration; :mod:`segen.steady` is an independent check.

Steady-state criterion
----------------------
A relaxing quantity ``q`` with time scale ``T`` is ``T |dq/dt|`` away from its limit.
The run stops at the first step (after ``10 T_u``) where both

    max_j |dphi_j/dth| * 3 T <= steady_tol   and   max_j |duh_j/dth| * 3 T_u <= steady_tol,

with ``T_u`` the momentum time of :func:`segen.numbers.time_scales` and
``T = max(T_phi, T_meas)``: ``T_phi`` the relaxation time of the linearised problem,
``T_meas`` the decay time of ``max |dphi/dth|`` measured over the last doubling of th
(capped at ``100 T_phi``), which covers modes slower than the linear estimate; factor
3 for safety. Or at ``t_max``, whichever comes first. ``steady_tol`` is thus the
accuracy wanted of the steady fields (default 1e-9 in phi and uh; measured:
continuing three paper runs to ``steady_tol = 1e-13`` moves phi by <= 7.3e-10).
"""

from __future__ import annotations

import json
import logging
import math
import time
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from . import __version__
from .energetics import ATTRS, ENERGIES, RATES, energies, energy_change, rate_vector
from .model import STRESS_I_REG, ShearCell
from .numbers import (
    degree_of_mixing,
    froude,
    peclet,
    richardson,
    schmidt,
    segregation_rheology_peclet,
    stress_number,
    time_scales,
)
from .parameters import Parameters
from .solver import Integration, SignChange, integrate

if TYPE_CHECKING:  # xarray is imported where the Dataset is built (start-up time)
    import xarray as xr

__all__ = [
    "simulate", "run_summary", "ResolutionWarning", "equilibrium_time", "DEFAULT_CELLS",
    "RUN_OPTIONS",
    "check_run_options", "resolved_options",
]

log = logging.getLogger(__name__)
DEFAULT_CELLS = 200
#: Safety factor of the steady-state criterion.
STEADY_SAFETY = 3.0
#: Relative balance that defines "reached equilibrium" (see :func:`equilibrium_time`).
EQUILIBRIUM_BAND = 1e-2


class ResolutionWarning(UserWarning):
    """The grid is too coarse for a monotone concentration (cell Péclet > 2)."""


def equilibrium_time(
    t: np.ndarray, imbalance: np.ndarray, scale: np.ndarray, band: float = EQUILIBRIUM_BAND
) -> float | None:
    """First time after which a budget stays balanced: ``|dE/dt| <= band * scale``.

    "Reached equilibrium" means the source and sink of an energy balance each other
    to ``band`` (1 %) of their magnitude, for good: for the KE, ``|Sigma_k - Psi_mu|
    <= 0.01 (Sigma_k + Psi_mu)`` (shear-friction equilibrium); for the GPE,
    ``|Psi_gps - Psi_gpd| <= 0.01 (|Psi_gps| + |Psi_gpd|)`` (segregation-diffusion
    equilibrium).

    Parameters
    ----------
    t : ndarray
        Output times [th].
    imbalance : ndarray
        The rate of change dE/dth at ``t`` [1].
    scale : ndarray
        The sum of the magnitudes of the terms at ``t`` [1].
    band : float
        Relative tolerance of the balance.

    Returns
    -------
    float or None
        The time [th], linearly interpolated between the last output outside the band
        and the first inside it; None if the budget is not balanced at the end.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        excess = np.abs(imbalance) - band * np.abs(scale)
    excess = np.where(np.isfinite(excess), excess, 1.0)
    if excess[-1] > 0:
        return None
    outside = np.nonzero(excess > 0)[0]
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    w = excess[k] / (excess[k] - excess[k + 1])
    return float(t[k] + w * (t[k + 1] - t[k]))


def simulate(
    parameters: Parameters,
    *,
    n_cells: int = DEFAULT_CELLS,
    initial: str | ArrayLike | Callable[[np.ndarray], ArrayLike] = "graded",
    method: str = "BandedBDF",
    rtol: float = 1e-8,
    atol: float | None = None,
    steady_tol: float = 1e-9,
    t_max: float = 1e8,
    outputs_per_decade: int = 20,
    max_wall_time: float | None = None,
    stress_regularisation: float = STRESS_I_REG,
    progress: Callable[[float], None] | None = None,
) -> xr.Dataset:
    """Shear a layer from rest until segregation and remixing balance.

    Parameters
    ----------
    parameters : Parameters
        The run (see :func:`segen.parameters.paper_parameters`).
    n_cells : int
        Number of finite-volume cells N.
    initial : str, array_like or callable
        Initial concentration (see :meth:`ShearCell.initial_state`); velocity at rest.
    method : {"BandedBDF", "BDF", "Radau", "LSODA"}
        Stiff integrator: :class:`segen.bdf.BandedBDF` (default; scipy's BDF algorithm,
        step for step, with compiled banded linear algebra) or one of scipy's.
    rtol, atol : float
        Integrator tolerances (``atol`` defaults to ``rtol / 100``) [1].
    steady_tol : float
        Accuracy wanted of the steady fields; sets the stopping criterion [1].
    t_max : float
        Time limit [th].
    outputs_per_decade : int
        Log-spaced output times from th = 1e-3.
    max_wall_time : float, optional
        Wall-clock limit [s].
    stress_regularisation : float
        ``I_reg`` of the start-from-rest regularisation (:data:`segen.model.STRESS_I_REG`).
    progress : callable, optional
        Called with th after every step.

    Returns
    -------
    xarray.Dataset
        Fields ``u`` [m s-1], ``phi`` [1] on (time, z); energies, budget terms and
        rates on time; cumulative integrals ``int_<term>``; budget residuals; a JSON
        ``summary`` attribute (also returned by :func:`segen.io.summary_of`).

    Raises
    ------
    segen.solver.SolverError
        If the integrator fails (the message says when, why and what to try).
    """
    return _dataset(*_integrate(
        parameters, n_cells=n_cells, initial=initial, method=method, rtol=rtol, atol=atol,
        steady_tol=steady_tol, t_max=t_max, outputs_per_decade=outputs_per_decade,
        max_wall_time=max_wall_time, stress_regularisation=stress_regularisation,
        progress=progress))


def run_summary(
    parameters: Parameters,
    progress: Callable[[float], None] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """The summary of :func:`simulate` (what ``segen run`` prints), without the Dataset.

    The same integration and the same numbers as ``summary_of(simulate(...))``; it
    skips building the ``xarray.Dataset`` (and importing xarray), which is most of
    the start-up of a short ``segen run``.

    Parameters
    ----------
    parameters : Parameters
        The run.
    progress : callable, optional
        Called with th after every step.
    **options
        Options of :func:`simulate` (:data:`RUN_OPTIONS`).
    """
    unknown = set(options) - set(RUN_OPTIONS)
    if unknown:
        raise ValueError(f"unknown run option(s) {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(RUN_OPTIONS)})")
    full = resolved_options(options)
    return _record(*_integrate(parameters, progress=progress, **full))[2]


def _integrate(
    parameters: Parameters,
    *,
    n_cells: int,
    initial: str | ArrayLike | Callable[[np.ndarray], ArrayLike],
    method: str,
    rtol: float,
    atol: float | None,
    steady_tol: float,
    t_max: float,
    outputs_per_decade: int,
    max_wall_time: float | None,
    stress_regularisation: float,
    progress: Callable[[float], None] | None,
) -> tuple[ShearCell, Integration, dict[str, Any]]:
    """The integration of :func:`simulate`: the model, its result and the options."""
    if not (rtol > 0 and math.isfinite(rtol)):
        raise ValueError(f"rtol = {rtol!r} must be positive")
    if atol is None:
        atol = rtol * 1e-2
    if not (atol > 0 and math.isfinite(atol)):
        raise ValueError(f"atol = {atol!r} must be positive")
    if not (steady_tol > 0):
        raise ValueError(f"steady_tol = {steady_tol!r} must be positive")
    if not (t_max > 0):
        raise ValueError(f"t_max = {t_max!r} must be positive")
    if int(n_cells) != n_cells:
        raise ValueError(f"n_cells = {n_cells!r} must be an integer")
    model = ShearCell(parameters, n_cells, stress_regularisation)
    pe_cell = model.cell_peclet()
    if pe_cell > 2.0:
        warnings.warn(
            f"cell Péclet number {pe_cell:.3g} > 2 with {model.n_cells} cells: the centred "
            f"concentration flux may overshoot [0, 1]; use at least "
            f"{math.ceil(pe_cell * model.n_cells / 2)} cells",
            ResolutionWarning,
            stacklevel=3,  # the caller of simulate or run_summary
        )
    y0 = model.initial_state(initial)
    ts = time_scales(parameters).nondimensional()
    T_u, T_phi = max(ts["momentum"], 1e-3), ts["relaxation"]
    t_min = 10.0 * T_u

    checkpoints: list[tuple[float, float]] = []  # (th, max |dphi/dth|) as th doubles

    def steady(t: float, y: np.ndarray, dy: np.ndarray) -> bool:
        if t < t_min:
            return False
        du, dphi = np.abs(dy[0::2]).max(), np.abs(dy[1::2]).max()
        if not checkpoints or t >= 2.0 * checkpoints[-1][0]:
            checkpoints.append((t, dphi))
        # The decay time measured since the last checkpoint at or before t/2, when the
        # rate decays more slowly than T_phi says (capped at 100 T_phi).
        T = T_phi
        past = [c for c in checkpoints if c[0] <= 0.5 * t]
        if past:
            t_c, r_c = past[-1]
            T_meas = (t - t_c) / math.log(r_c / dphi) if 0 < dphi < r_c else math.inf
            T = max(T_phi, min(T_meas, 100.0 * T_phi))
        return bool(
            du * STEADY_SAFETY * T_u <= steady_tol and dphi * STEADY_SAFETY * T <= steady_tol
        )

    def psi_gpd(t: float, y: np.ndarray) -> float:
        return float(rate_vector(model, y)[1])

    n_dec = max(1, int(outputs_per_decade))
    first = min(-3.0, math.log10(t_max) - 1.0)
    out_t = np.logspace(first, math.log10(t_max), int(n_dec * (math.log10(t_max) - first)) + 1)
    res = integrate(
        model.rhs, y0, t_max=t_max, output_times=out_t, method=method, rtol=rtol, atol=atol,
        jac=model.jacobian, jac_banded=model.jacobian_banded, bandwidth=model.bandwidth,
        steady=steady, integrand=lambda t, y: rate_vector(model, y),
        sign_changes=[SignChange("phase", psi_gpd, direction=-1, t_min=t_min, component=1)],
        max_wall_time=max_wall_time, progress=progress,
    )
    options = dict(n_cells=model.n_cells, method=method, rtol=rtol, atol=atol,
                   steady_tol=steady_tol, t_max=t_max, outputs_per_decade=outputs_per_decade,
                   max_wall_time=max_wall_time, stress_regularisation=stress_regularisation,
                   initial=initial if isinstance(initial, str) else "user profile")
    return model, res, options


#: Options of :func:`simulate` that a config or study file may set, with their types.
RUN_OPTIONS: dict[str, tuple[type, ...]] = {
    "n_cells": (int,), "initial": (str,), "method": (str,), "rtol": (int, float),
    "atol": (int, float, type(None)), "steady_tol": (int, float), "t_max": (int, float),
    "outputs_per_decade": (int,), "max_wall_time": (int, float, type(None)),
    "stress_regularisation": (int, float),
}


def check_run_options(options: dict[str, Any]) -> None:
    """Raise a ValueError naming the first unknown or mistyped option of :func:`simulate`."""
    for key, value in options.items():
        if key not in RUN_OPTIONS:
            raise ValueError(f"unknown run option {key!r} (known: {', '.join(RUN_OPTIONS)})")
        if isinstance(value, bool) or not isinstance(value, RUN_OPTIONS[key]):
            raise ValueError(f"run option {key} = {value!r} has the wrong type")


def resolved_options(options: dict[str, Any]) -> dict[str, Any]:
    """The options :func:`simulate` will use: ``options`` over its defaults.

    These are stored in every run's summary, so that a study can tell whether a
    finished file was made with the options it asks for.
    """
    import inspect

    sig = inspect.signature(simulate)
    out = {k: sig.parameters[k].default for k in RUN_OPTIONS}
    out.update(options)
    if out["atol"] is None:
        out["atol"] = out["rtol"] * 1e-2
    return out


def _budget_residual(dE: np.ndarray, I: np.ndarray, I_abs: np.ndarray, signs: list[float],
                     cols: list[int]) -> np.ndarray:
    """``[E(t) - E(0) - int sum(terms)] / int sum |terms|`` (MODEL.md section 5).

    ``dE = E(t) - E(0)`` comes from :func:`segen.energetics.energy_change`.
    """
    integral = sum(s * I[:, c] for s, c in zip(signs, cols, strict=True))
    scale = sum(I_abs[:, c] for c in cols)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (dE - integral) / scale
    r[0] = 0.0
    return np.asarray(r)


def _dataset(model: ShearCell, res: Integration, options: dict[str, Any]) -> xr.Dataset:
    import xarray as xr

    v, coords, _, attrs = _record(model, res, options)
    ds = xr.Dataset(v, coords=coords)
    ds.attrs = attrs
    return ds


def _record(
    model: ShearCell, res: Integration, options: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], dict[str, Any]]:
    """Variables, coordinates, summary and attributes of a run (numpy only)."""
    prm = model.parameters
    h, u0, N = model.depth, prm.cell.u0, model.n_cells
    t = res.t
    uh, phi = model.split(res.y)
    E = energies(model, res.y)
    dE = energy_change(model, res.y, res.y[0])
    R = np.array([rate_vector(model, y) for y in res.y])
    zc = model.grid.centres
    coords = {
        "time": ("time", t, {"units": "1", "long_name": "nondimensional time t u0/h",
                             "symbol": "th"}),
        "z": ("z", zc, {"units": "m", "long_name": "height above the fixed wall",
                        "axis": "Z", "positive": "up"}),
        "t_s": ("time", t * h / u0, {"units": "s", "long_name": "time"}),
        "zh": ("z", zc / h, {"units": "1", "long_name": "nondimensional height z/h"}),
    }
    # Build all variables first and the Dataset once (assigning one by one is slow).
    v: dict[str, Any] = {}
    v["u"] = (("time", "z"), uh * u0, {"units": "m s-1", "long_name": "streamwise velocity"})
    v["phi"] = (("time", "z"), phi,
                {"units": "1", "long_name": "small-grain concentration", "symbol": "phi_s"})
    for k, name in enumerate(ENERGIES):
        v[name] = ("time", E[:, k], ATTRS[name])
    for k, name in enumerate(RATES):
        v[name] = ("time", R[:, k], ATTRS[name])
        v[f"int_{name}"] = ("time", res.integrals[:, k],
                             {"units": "1", "long_name": f"time integral of {name} from th = 0"})
    v["dE_gp_dt"] = ("time", R[:, 0] - R[:, 1], ATTRS["dE_gp_dt"])
    v["dE_k_dt"] = ("time", R[:, 2] - R[:, 3], ATTRS["dE_k_dt"])
    v["dE_ks_dt"] = ("time", R[:, 6] - R[:, 7] + R[:, 4] - R[:, 5], ATTRS["dE_ks_dt"])
    Ia = res.abs_integrals
    v["budget_residual_gp"] = (
        "time", _budget_residual(dE[:, 0], res.integrals, Ia, [1, -1], [0, 1]),
        {"units": "1", "long_name": "relative residual of the GPE budget"})
    v["budget_residual_k"] = (
        "time", _budget_residual(dE[:, 1], res.integrals, Ia, [1, -1], [2, 3]),
        {"units": "1", "long_name": "relative residual of the mixture KE budget"})
    v["budget_residual_ks"] = (
        "time", _budget_residual(dE[:, 2], res.integrals, Ia, [1, -1, 1, -1], [6, 7, 4, 5]),
        {"units": "1", "long_name": "relative residual of the species KE budget"})
    v["M"] = ("time", degree_of_mixing(phi, prm.cell.phi_mean, 1.0 / N),
               {"units": "1", "long_name": "degree of mixing", "symbol": "M_phi"})
    # dimensional copies of the energetics (per unit area)
    mat = prm.material
    e_scale = mat.grain_density * mat.solids_fraction * mat.gravity * h * h
    r_scale = e_scale * u0 / h
    for name in (*ENERGIES, *RATES, "dE_gp_dt", "dE_k_dt", "dE_ks_dt"):
        is_energy = name in ENERGIES
        v[f"{name}_dim"] = (
            "time", v[name][1] * (e_scale if is_energy else r_scale),
            {"units": "J m-2" if is_energy else "W m-2",
             "long_name": ATTRS[name]["long_name"] + " (dimensional, per unit area)"},
        )
    mass0, mass1 = float(np.sum(phi[0])), float(np.sum(phi[-1]))
    fq_end = model.face_quantities(res.y[-1])
    phase = res.crossings.get("phase", [])
    Egp, Ek, Eks = (float(x) for x in E[-1])
    summary: dict[str, Any] = {
        "mu0": prm.cell.mu0,
        "size_ratio": prm.material.size_ratio,
        "h": h,
        "t_end": float(t[-1]),
        "t_end_s": float(t[-1] * h / u0),
        "steady": res.steady,
        "status": res.status,
        "E_gp": Egp,
        "E_k": Ek,
        "E_k_species": Eks,
        "Ri": float(richardson(Egp, Ek)),
        "E_gp_fraction": Egp / (Egp + Ek),
        "M": float(v["M"][1][-1]),
        "mass_error": (mass1 - mass0) / mass0,
        "n_cells": N,
        "wall_time_s": res.wall_time,
        "nfev": res.nfev,
        "njev": res.njev,
        "nlu": res.nlu,
        "n_steps": res.n_steps,
        "method": res.method,
        "rtol": res.rtol,
        "atol": res.atol,
        "steady_tol": options["steady_tol"],
        "t_max": options["t_max"],
        "initial": options["initial"],
        "outputs_per_decade": options["outputs_per_decade"],
        "max_wall_time": options["max_wall_time"],
        "stress_regularisation": options["stress_regularisation"],
        "Pe": peclet(prm),
        "Sc": schmidt(prm),
        "Sc_tangent": schmidt(prm, "tangent"),
        "Pe_sr": segregation_rheology_peclet(prm),
        "Pe_sr_tangent": segregation_rheology_peclet(prm, "tangent"),
        "Fr": froude(prm),
        "Pi": stress_number(prm),
        "phase_time": phase[0] if phase else None,
        "ke_equilibrium_time": equilibrium_time(t[1:], (R[:, 2] - R[:, 3])[1:],
                                                (R[:, 2] + R[:, 3])[1:]),
        "gpe_equilibrium_time": equilibrium_time(t[1:], (R[:, 0] - R[:, 1])[1:],
                                                 (np.abs(R[:, 0]) + np.abs(R[:, 1]))[1:]),
        "budget_residual_gp": float(v["budget_residual_gp"][1][-1]),
        "budget_residual_k": float(v["budget_residual_k"][1][-1]),
        "budget_residual_ks": float(v["budget_residual_ks"][1][-1]),
        "wall_stress": float(fq_end.stress[-1] / prm.cell.p0),
        "inertial_min": float(np.nanmin(fq_end.inertial[1:-1])),
        "inertial_max": float(np.nanmax(fq_end.inertial[1:-1])),
        "phi_min": float(phi.min()),
        "phi_max": float(phi.max()),
        "cell_peclet": model.cell_peclet(),
    }
    attrs = {
        "title": "segen shear-cell run",
        "Conventions": "CF-1.8",
        "source": f"segen {__version__}",
        "segen_version": __version__,
        "history": f"{time.strftime('%Y-%m-%dT%H:%M:%S')} segen.simulate",
        "parameters": prm.to_json(),
        "initial_state": options["initial"],
        "stress_regularisation": model.stress_regularisation,
        "solver": json.dumps({k: summary[k] for k in ("method", "rtol", "atol", "nfev", "njev",
                                                      "nlu", "n_steps", "status")}),
        "summary": json.dumps(summary),
    }
    return v, coords, summary, attrs
