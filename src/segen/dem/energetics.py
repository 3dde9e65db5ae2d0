"""The paper's energetics measured on the particles of one DEM run (no files here).

Three views of the same run (``docs/dem.md``, "The energetics of the atlas"):

* **The grains' budgets** (``energy.txt``, :mod:`segen.dem.energy`): the kinetic energy
  of the flowing grains, ``dE_k/dt = P_plate + P_gravity + P_wall - D_contacts -
  dU_el/dt`` (:func:`segen.dem.energy.energy_budget`), and their gravitational potential
  energy ``E_gp = g sum m z``, ``dE_gp/dt = -P_gravity`` (``P_gravity = -g sum m v_z``,
  integrated over every step). Each residual is summed over the intervals of the record
  and set against its standard error, that of the GPE test of ``segen dem-compare``
  (:func:`segen.dem.compare.budget_closure`: variance and lag-1 autocovariance of the
  interval residuals); a budget *closes* when ``|residual| <= 3`` standard errors.
* **The same budgets from the coarse-grained fields** (:func:`segen.budget`, the
  mixture): the frictional dissipation ``Psi_mu = int T:D dz`` of the coarse-grained
  stress (contact and kinetic) and mean shear, and the plate work ``Sigma_k``, beside the grains'
  ``P_plate`` and ``D_contacts`` (per unit area).  The mean-field ``T:D`` is the work of
  the stress on the *mean* flow; the grains dissipate it and, besides, what the plate
  does on the slip between its speed and the grains' mean speed under it (``P_plate
  (1 - u(h)/u_plate)``), which no field inside the layer sees.
* **The paper's numbers** (sections 4-5, ``docs/model.md`` sections 5-6), on the scales
  ``h`` (the equivalent depth), ``u0`` (the grains' mean speed at ``z = h``) and
  ``rho Phi_b g h^2``: ``E_gp`` of each species (``int (Phi/Phi_b) phi_nu z dz / h^2``,
  ``z`` from the bottom of the fields, the paper's reference state ``z = 0`` at the fixed
  wall), the mean-flow ``E_k = (Fr^2/2) int (Phi/Phi_b) uh^2 dzh`` of the mixture (the
  paper's ``E_k^(s)``) and of each species, ``Ri = E_gp^(s)/E_k``, the partition, ``M``,
  ``Pe = cB rho g h S(phibar) / (cA P0)`` with the measured ``cA``, ``cB``, ``cE``, the
  measured ``Sc = nu_g / D`` with ``nu_g = T_xz / (rho Phi gammadot)`` and the measured
  diffusivity ``D`` (both layer means over the diffusivity's height bins), ``Pe_sr =
  Pe / Sc``, the time of the sign change of ``Psi_gpd`` (the paper's two energetic
  phases) and the KE and GPE equilibrium times (:func:`settling_time`).

:func:`fit_power_law` and :func:`verdicts` turn the numbers of several runs into the
paper's Figure 3 fit and a verdict on each of its claims.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray
from scipy.integrate import cumulative_trapezoid, trapezoid

__all__ = [
    "CLOSES_WITHIN",
    "grain_scales",
    "grain_budgets",
    "field_energetics",
    "paper_numbers",
    "phase_time",
    "settling_time",
    "balance_time",
    "running_mean",
    "PowerLawFit",
    "fit_power_law",
    "verdicts",
]

FloatArray = NDArray[np.float64]

#: A budget closes when its residual is at most this many standard errors.
CLOSES_WITHIN = 3.0


# --- units ----------------------------------------------------------------------------
def grain_scales(run: Mapping[str, Any]) -> dict[str, float]:
    """SI factors of the run's LJ units (``d_l = 1``, density 1, ``g = 1``).

    Returns
    -------
    dict
        ``time`` [s per sqrt(d_l/g)], ``energy_area`` [J m-2 per rho g d_l^4 / d_l^2],
        ``power_area`` [W m-2 per rho g^(3/2) d_l^(7/2) / d_l^2] and ``area`` (``Lx Ly``
        in d_l^2): divide a grain total of ``energy.txt`` by ``area`` and multiply it by
        the factor to get the value per unit area in SI.
    """
    d = float(run["si_length_m"])
    rho = float(run["si_density_kg_m3"])
    g = float(run["si_gravity_m_s2"])
    return {"time": math.sqrt(d / g), "energy_area": rho * g * d * d,
            "power_area": rho * g**1.5 * d**1.5, "area": float(run["Lx"]) * float(run["Ly"])}


# --- the grains' budgets --------------------------------------------------------------
def _closure(residual: float, se: float) -> dict[str, Any]:
    t = residual / se if se > 0 else math.nan
    return {"t_value": t, "closes": bool(math.isfinite(t) and abs(t) <= CLOSES_WITHIN)}


def grain_budgets(table: Mapping[str, FloatArray], start: float = 0.0) -> dict[str, Any]:
    """The KE and GPE budgets of the flowing grains from the rows of ``energy.txt``.

    Parameters
    ----------
    table : mapping
        Columns of ``energy.txt`` (:data:`segen.dem.energy.ENERGY_COLUMNS`), LJ units.
    start : float
        Fraction of the rows left out at the start, in ``[0, 1)`` [1] (0: the whole
        record, from the first interval).

    Returns
    -------
    dict
        ``ke``: :func:`segen.dem.energy.energy_budget` with ``closes`` (``|t| <= 3``);
        ``gpe``: the residual ``sum (Delta E_gp + Delta t P_gravity)``, its standard
        error, ``t_value``, ``relative`` (over ``int |P_gravity| dt``), ``change`` and
        ``closes``. Energies [rho g d_l^4], the whole cell.
    """
    from segen.dem.compare import _sum_with_error
    from segen.dem.energy import energy_budget

    n_rows = len(np.asarray(table["time"]))
    skip = max(1, int(start * n_rows))
    ke = energy_budget(table, skip=skip)
    ke.update(_closure(ke["residual"], ke["standard_error"]))
    t = np.asarray(table["time"], dtype=float)
    E = np.asarray(table["E_gp"], dtype=float)
    Pg = np.asarray(table["P_gravity"], dtype=float)[skip:]
    dt = np.diff(t)[skip - 1:]
    r = np.diff(E)[skip - 1:] + dt * Pg
    res, se = _sum_with_error(r)
    scale = float(np.sum(dt * np.abs(Pg)))
    gpe = {"residual": res, "standard_error": se,
           "relative": res / scale if scale > 0 else math.nan,
           "change": float(E[-1] - E[skip - 1]), "n": int(r.size)}
    gpe.update(_closure(res, se))
    return {"ke": ke, "gpe": gpe, "start": start, "rows": n_rows}


# --- helpers on noisy series ----------------------------------------------------------
def running_mean(a: FloatArray, window: int) -> FloatArray:
    """Centred running mean over ``window`` samples (shorter windows at the ends)."""
    a = np.asarray(a, dtype=float)
    w = max(1, int(window))
    if w == 1 or a.size == 0:
        return a.copy()
    c = np.concatenate([[0.0], np.cumsum(a)])
    k = np.arange(a.size)
    lo = np.clip(k - w // 2, 0, a.size)
    hi = np.clip(k + (w - w // 2), 0, a.size)
    return np.asarray((c[hi] - c[lo]) / (hi - lo))


def settling_time(t: FloatArray, E: FloatArray, *, band: float = 0.05,
                  window: int | None = None, final_fraction: float = 0.25) -> float | None:
    """First time after which an energy stays near its final value, from noisy samples.

    The equilibrium time of the paper (``dE/dt -> 0``) on a DEM record: the running
    mean of ``E`` (``window`` samples, default a twentieth of the record, at least 3)
    enters, and does not leave again, the band ``E_final +- band |E_final - E_0|``,
    with ``E_final`` the mean of the last ``final_fraction`` of the record and ``E_0``
    the first sample; the band is widened to twice the standard deviation of the
    running mean over that last part where the noise is larger.

    An energy whose linear drift over that last part exceeds the band has not settled.

    Returns
    -------
    float or None
        The time [units of ``t``], linearly interpolated at the last entry into the
        band; ``t[0]`` if the series is never outside; None for fewer than 4 samples
        or a series still drifting at its end.
    """
    t = np.asarray(t, dtype=float)
    E = np.asarray(E, dtype=float)
    n = E.size
    if n < 4:
        return None
    w = window if window is not None else max(3, n // 20)
    m = running_mean(E, w)
    k_end = max(1, int(final_fraction * n))
    final = float(np.mean(E[-k_end:]))
    width = max(band * abs(final - float(E[0])), 2.0 * float(np.std(m[-k_end:])))
    # still drifting over the final part: not settled (its end is no final value)
    tail_t = t[-k_end:]
    if k_end >= 2 and np.ptp(tail_t) > 0:
        slope = float(np.polyfit(tail_t, E[-k_end:], 1)[0])
        if abs(slope) * float(np.ptp(tail_t)) > width:
            return None
    excess = np.abs(m - final) - width
    outside = np.nonzero(excess > 0)[0]
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    if k >= n - 1:
        return None
    f = excess[k] / (excess[k] - excess[k + 1])
    return float(t[k] + f * (t[k + 1] - t[k]))


def balance_time(t: FloatArray, E: FloatArray, scale: FloatArray, *, band: float = 0.01,
                 half_window: int | None = None) -> float | None:
    """First time after which ``|dE/dt| <= band * scale`` for good, on a noisy record.

    The continuum's equilibrium time (:func:`segen.cell.simulation.equilibrium_time`:
    the source and the sink of the budget balance to 1 % of their magnitude) with the
    rate taken over ``2 half_window`` rows, ``(E[k+w] - E[k-w]) / (t[k+w] - t[k-w])``
    (default ``w`` a fiftieth of the record, at least 5 rows: the grains' ``E_k`` of
    one row scatters by about 15 % in a 6 x 6 cell), which averages out the
    collisional noise of the samples; ``scale`` is the running mean of the budget's
    sum of magnitudes over the same rows (for the grains' KE, ``P_plate +
    D_contacts``).

    Returns
    -------
    float or None
        The time [units of ``t``]; None if not balanced at the end, or fewer than 3
        rows.
    """
    from segen.cell.simulation import equilibrium_time

    t = np.asarray(t, dtype=float)
    E = np.asarray(E, dtype=float)
    n = E.size
    w = half_window if half_window is not None else max(5, n // 50)
    if n < 2 * w + 1 or n < 3:
        return None
    k = np.arange(w, n - w)
    rate = (E[k + w] - E[k - w]) / (t[k + w] - t[k - w])
    sc = running_mean(np.nan_to_num(np.asarray(scale, dtype=float)), 2 * w + 1)[k]
    return equilibrium_time(t[k], rate, sc, band)


def _tails(rows: Sequence[Mapping[str, Any]]) -> str:
    """The runs whose steady ``Psi_gpd`` (last fifth) is within 2 standard errors of 0."""
    near = [str(r.get("name", "?")) for r in rows
            if r["phase"].get("tail_standard_error") is not None
            and abs(r["phase"]["tail"]) <= 2 * r["phase"]["tail_standard_error"]]
    if not near:
        return ""
    return (f"; the mean of Psi_gpd over the last fifth of the record is within 2 standard "
            f"errors of zero in {len(near)} run(s) ({', '.join(near)}), where the steady "
            "sign is not resolved")


def phase_time(t: FloatArray, psi_gpd: FloatArray, window: int | None = None
               ) -> dict[str, Any]:
    """The sign change of ``Psi_gpd`` (positive, then negative): the two energetic phases.

    From a graded start (small grains on top) diffusion first lowers the small grains'
    GPE (``dphi/dz > 0``: ``Psi_gpd > 0``); once segregation has inverted the profile it
    raises it (``Psi_gpd < 0``). On the noisy DEM series the running mean (``window``
    samples, default a twentieth of the record, at least 3) is used.

    Returns
    -------
    dict
        ``time`` (the first + to - crossing of the running mean, interpolated; None if
        it never crosses), ``last_time`` (the last + to - crossing: near the balance
        the noise makes the running mean cross zero more than once, and the change lies
        between the two), ``positive_then_negative`` (it starts positive, crosses, and
        its last fifth is negative on average), ``crossings`` (sign changes of the
        running mean), ``tail`` and ``tail_standard_error`` (the mean of ``Psi_gpd``
        over the last fifth of the record and its batch-means standard error from 5
        blocks, so that a steady ``Psi_gpd`` that cannot be told from zero shows as
        such; None for fewer than 10 samples).
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(psi_gpd, dtype=float)
    n = p.size
    if n < 4:
        return {"time": None, "last_time": None, "positive_then_negative": False,
                "crossings": 0, "tail": None, "tail_standard_error": None}
    w = window if window is not None else max(3, n // 20)
    m = running_mean(p, w)
    s = np.sign(m)
    change = np.nonzero((s[:-1] > 0) & (s[1:] < 0))[0]
    crossings = int(np.count_nonzero(s[:-1] * s[1:] < 0))
    def at(k: int) -> float:
        f = m[k] / (m[k] - m[k + 1])
        return float(t[k] + f * (t[k + 1] - t[k]))

    time = at(int(change[0])) if change.size else None
    last = at(int(change[-1])) if change.size else None
    last_fifth = p[-max(1, n // 5):]
    tail = float(np.mean(last_fifth))
    tail_se = None
    if last_fifth.size >= 10:
        blocks = [float(np.mean(b)) for b in np.array_split(last_fifth, 5)]
        tail_se = float(np.std(blocks, ddof=1) / math.sqrt(5))
    return {"time": time, "last_time": last, "crossings": crossings,
            "positive_then_negative": bool(m[0] > 0 and time is not None and tail < 0),
            "tail": tail, "tail_standard_error": tail_se}


# --- the budgets of the coarse-grained fields beside the grains' ----------------------
def _steady_k0(n: int, start: float) -> int:
    return min(int(start * n), n - 1)


def field_energetics(ds: xr.Dataset, run: Mapping[str, Any],
                     table: Mapping[str, FloatArray] | None, cell: Any,
                     start: float = 0.5) -> dict[str, Any]:
    """``segen.budget`` of the mixture on the fields against the grains' powers.

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields (SI, profiles along z over time, with stress).
    run : mapping
        ``run.json``.
    table : mapping or None
        ``energy.txt`` (LJ units); None leaves out the grains' side.
    cell : segen.dem.compare.DemCell
        The run's equivalent depth, top velocity and plate velocity.
    start : float
        Fraction of the fields' record before the steady window [1]; the grains'
        rows are averaged over the same times.

    Returns
    -------
    dict
        Steady means per unit area [W m-2, J m-2]: ``Psi_mu``, ``Sigma_k`` (of
        ``segen.budget``, over the whole grid), ``Psi_mu_layer`` (``int_0^h T:D dz``),
        ``work_top`` (``T_xz u`` at ``z = h``), the grains' ``P_plate``, ``D_contacts``,
        ``E_k`` (translation and rotation, fluctuations included), the fields' mean-flow
        ``E_k_mean_flow``; ratios ``Psi_mu_over_P_plate``, ``Psi_mu_over_D_contacts``,
        ``top_speed_ratio`` (``u(h)/u_plate``), ``slip_power`` (``P_plate (1 -
        u(h)/u_plate)``), ``unexplained`` (``D_contacts - Psi_mu - slip_power``) and its
        fraction of ``D_contacts``; and ``profile``: ``z/h``, the steady ``T:D`` density
        [W m-3] and its running integral over ``P_plate`` (``cumulative_over_P_plate``).
    """
    from segen.energy.field_budget import budget

    b = budget(ds, species="mixture")
    nt = ds.sizes["time"]
    k0 = _steady_k0(nt, start)
    z = ds.z.values
    h = float(cell.depth)
    psi_mu = float(np.mean(b.Psi_mu.values[k0:]))
    sigma_k = float(np.mean(b.Sigma_k.values[k0:]))
    dens = np.nanmean(b.Psi_mu_density.values[k0:], axis=0)
    cum = cumulative_trapezoid(np.nan_to_num(dens), z, initial=0.0)
    layer = float(np.interp(h, z, cum))
    st = ds.isel(time=slice(k0, None)).mean("time")
    work_top = float(np.interp(h, z, st.T_xz.values) * np.interp(h, z, st.u.values))
    rho = float(ds.attrs["grain_density"])
    E_k_field = float(np.mean(trapezoid(0.5 * rho * np.nan_to_num(
        ds.solids_fraction.values[k0:] * ds.u.values[k0:] ** 2), z, axis=-1)))
    out: dict[str, Any] = {"Psi_mu": psi_mu, "Sigma_k": sigma_k, "Psi_mu_layer": layer,
                           "work_top": work_top, "E_k_mean_flow": E_k_field}
    top_ratio = (cell.top_velocity / cell.plate_velocity) if cell.plate_velocity else math.nan
    out["top_speed_ratio"] = top_ratio
    P_plate = math.nan
    if table is not None:
        sc = grain_scales(run)
        t_lj = np.asarray(table["time"], dtype=float)
        t0 = float(ds.time.values[k0]) / sc["time"]
        sel = np.nonzero(t_lj >= t0)[0]
        sel = sel[sel >= 1]
        if sel.size:
            per = sc["power_area"] / sc["area"]
            P_plate = float(np.mean(np.asarray(table["P_plate"])[sel])) * per
            D = float(np.mean(np.asarray(table["D_contacts"])[sel])) * per
            Ek = float(np.mean(np.asarray(table["E_k"])[sel])) * sc["energy_area"] / sc["area"]
            slip = P_plate * (1.0 - top_ratio) if math.isfinite(top_ratio) else math.nan
            out.update({
                "P_plate": P_plate, "D_contacts": D, "E_k": Ek,
                "Psi_mu_over_P_plate": psi_mu / P_plate,
                "Psi_mu_over_D_contacts": psi_mu / D,
                "Psi_mu_layer_over_D_contacts": layer / D,
                "work_top_over_P_plate": work_top / P_plate,
                "slip_power": slip,
                "unexplained": D - psi_mu - slip,
                "unexplained_fraction": (D - psi_mu - slip) / D,
                "E_k_mean_flow_over_E_k": E_k_field / Ek,
            })
    out["profile"] = {"z_over_h": (z / h).tolist(), "T_D": np.nan_to_num(dens).tolist(),
                      "cumulative_over_P_plate": (cum / P_plate).tolist()
                      if math.isfinite(P_plate) else None}
    return out


# --- the paper's numbers --------------------------------------------------------------
def paper_numbers(ds: xr.Dataset, cell: Any, closures: Mapping[str, float],
                  table: Mapping[str, FloatArray] | None = None,
                  run: Mapping[str, Any] | None = None, start: float = 0.5
                  ) -> dict[str, Any]:
    """The paper's energies, numbers and times of one DEM run (module notes).

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields (SI; with stress and ``msd_z``).
    cell : segen.dem.compare.DemCell
        Depth ``h``, top velocity ``u0``, ``P0``, ``Phi_b`` of the run.
    closures : mapping
        Measured ``cA``, ``cB``, ``cE`` (``segen.dem.closures.measure_closures``).
    table, run : mapping, optional
        ``energy.txt`` and ``run.json``: the grains' KE equilibrium time.
    start : float
        Fraction of the record before the steady window [1].

    Returns
    -------
    dict
        ``E_gp_s``, ``E_gp_l``, ``E_k``, ``E_k_s``, ``E_k_l`` (steady, / rho Phi_b g h^2),
        ``Ri``, ``E_gp_fraction`` (``E_gp^(s)/(E_gp^(s) + E_k)``), ``M``, ``Pe``, ``Sc``,
        ``Pe_sr``, ``nu_g`` and ``D`` [m2 s-1], ``Sc_reference`` and ``Pe_sr_reference``
        (``docs/model.md`` section 6's reference state: ``nu_g0 = tau_0 / (rho Phi_b
        gammadot0)`` with the measured mean ``T_xz`` at the plate and ``D0 = cA
        gammadot0 dbar0^2``), ``phase`` (:func:`phase_time`, time in strain ``t u0/h``,
        with ``Psi_gpd`` of the measured closures on the fields), ``Psi_gps_negative``
        (fraction of snapshots), ``gpe_equilibrium_strain`` (:func:`settling_time` of
        the fields' ``E_gp^(s)``) and ``ke_equilibrium_strain`` (:func:`balance_time` of
        the grains' ``E_k`` against ``P_plate + D_contacts``; without ``table``
        :func:`settling_time` of the fields' mean-flow ``E_k``), ``strain_of_record``.
    """
    from segen.dem.closures import fit_diffusivity, local_state
    from segen.dem.compare import degree_of_mixing, gp_terms
    from segen.laws.segregation import segregation_function

    rho, g = cell.grain_density, cell.gravity
    h, u0, Phi_b = cell.depth, cell.top_velocity, cell.solids_fraction
    z = ds.z.values
    t = ds.time.values
    strain = t * u0 / h
    nt = t.size
    k0 = _steady_k0(nt, start)
    Phi = np.nan_to_num(ds.solids_fraction.values)
    phi = np.nan_to_num(ds.phi_s.values)
    u = np.nan_to_num(ds.u.values)
    e_scale = rho * Phi_b * g * h * h

    def integral(a: FloatArray) -> FloatArray:
        return np.asarray(trapezoid(a, z, axis=-1))

    E_gp_s = rho * g * integral(Phi * phi * z) / e_scale
    E_gp_l = rho * g * integral(Phi * (1 - phi) * z) / e_scale
    E_k = 0.5 * rho * integral(Phi * u * u) / e_scale
    E_k_s = 0.5 * rho * integral(Phi * phi * u * u) / e_scale
    steady = {k: float(np.mean(v[k0:])) for k, v in (
        ("E_gp_s", E_gp_s), ("E_gp_l", E_gp_l), ("E_k", E_k), ("E_k_s", E_k_s))}
    steady["E_k_l"] = steady["E_k"] - steady["E_k_s"]
    Ri = steady["E_gp_s"] / steady["E_k"]
    in_layer = z <= h
    st = ds.isel(time=slice(k0, None)).mean("time")
    M = degree_of_mixing(z[in_layer] / h, st.phi_s.values[in_layer],
                         st.solids_fraction.values[in_layer] / Phi_b)
    cA, cB, cE = (float(closures[k]) for k in ("cA", "cB", "cE"))
    R = cell.size_ratio
    S = float(segregation_function(cell.phi_mean, R, max(cE, 0.0)))
    Pe = cB * rho * g * h * S / (cA * cell.top_pressure)
    # Sc from the profiles: nu_g = T_xz / (rho Phi gammadot) and the measured D, both
    # at the diffusivity's height bins (the layer's interior) of the steady window
    if "msd_z" in ds:
        _, bins = fit_diffusivity(ds)
    else:  # fields without displacement statistics: no measured D
        bins = {"z": np.empty(0), "D": np.empty(0)}
    ls = local_state(st.expand_dims("time"))
    gd = np.abs(ls["gammadot"][0])
    with np.errstate(invalid="ignore", divide="ignore"):
        nu = np.abs(st.T_xz.values) / (rho * st.solids_fraction.values * gd)
    if bins["z"].size:
        nu_b = np.interp(bins["z"], z, nu)
        ok = np.isfinite(nu_b) & np.isfinite(bins["D"]) & (bins["D"] > 0)
        nu_g = float(np.mean(nu_b[ok])) if ok.any() else math.nan
        D = float(np.mean(bins["D"][ok])) if ok.any() else math.nan
    else:
        nu_g = D = math.nan
    Sc = nu_g / D if D > 0 else math.nan
    # the reference-state forms of docs/model.md (what segen's continuum runs report)
    gd0 = u0 / h
    dbar0 = cell.phi_mean * cell.d_l / R + (1 - cell.phi_mean) * cell.d_l
    tau0 = float(np.interp(h, z, np.abs(st.T_xz.values)))
    Sc_ref = (tau0 / (rho * Phi_b * gd0)) / (cA * gd0 * dbar0**2)
    measured = {"cA": cA, "cB": cB, "cE": max(cE, 0.0)}
    gp = gp_terms(ds, measured)
    phase = phase_time(strain, gp["Psi_gpd"])
    if phase["time"] is not None:
        phase["time"] = float(phase["time"])
    t_gp = settling_time(strain, E_gp_s)
    if table is not None and run is not None:
        sc = grain_scales(run)
        # the shear-friction balance of the grains: |dE_k/dt| <= 1 % (P_plate + D)
        t_ke = balance_time(np.asarray(table["time"], dtype=float) * sc["time"] * u0 / h,
                            np.asarray(table["E_k"], dtype=float),
                            np.abs(np.asarray(table["P_plate"], dtype=float))
                            + np.abs(np.asarray(table["D_contacts"], dtype=float)))
        ke_source = "grains (energy.txt): |dE_k/dt| <= 1 % of P_plate + D_contacts"
    else:
        t_ke = settling_time(strain, E_k)
        ke_source = "fields (mean flow)"
    return {
        **steady, "Ri": Ri, "E_gp_fraction": steady["E_gp_s"] / (steady["E_gp_s"]
                                                                  + steady["E_k"]),
        "M": M, "Pe": Pe, "S_phibar": S, "nu_g": nu_g, "D": D, "Sc": Sc,
        "Pe_sr": Pe / Sc if Sc > 0 else math.nan,
        "Sc_reference": Sc_ref, "Pe_sr_reference": Pe / Sc_ref,
        "phase": phase,
        "Psi_gps_negative": float(np.mean(gp["Psi_gps"] < 0)),
        "gpe_equilibrium_strain": t_gp, "ke_equilibrium_strain": t_ke,
        "ke_equilibrium_from": ke_source,
        "strain_of_record": float(strain[-1]),
        "series": {"strain": strain.tolist(), "E_gp_s": E_gp_s.tolist(),
                   "E_k": E_k.tolist(), "Psi_gpd": gp["Psi_gpd"].tolist(),
                   "Psi_gps": gp["Psi_gps"].tolist()},
    }


# --- Figure 3: the fit and the verdicts -----------------------------------------------
@dataclass(frozen=True)
class PowerLawFit:
    """``y = prefactor x^exponent``, least squares in log space, 95 % intervals.

    The intervals are Student-t with ``n - 2`` degrees of freedom (as
    :func:`segen.study.fits.fit_power_law` for the continuum studies).
    """

    exponent: float
    exponent_ci: tuple[float, float]
    prefactor: float
    r_squared: float
    n: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"exponent": self.exponent, "exponent_ci_low": self.exponent_ci[0],
                "exponent_ci_high": self.exponent_ci[1], "prefactor": self.prefactor,
                "r_squared": self.r_squared, "n": self.n}


def fit_power_law(x: Sequence[float], y: Sequence[float]) -> PowerLawFit | None:
    """Fit ``log10 y = log10 c + b log10 x``; None with fewer than 3 usable points.

    With fewer than 3 points no interval exists (``n - 2`` degrees of freedom), so no
    fit is reported rather than one without an honest interval.
    """
    from scipy import stats

    with np.errstate(divide="ignore", invalid="ignore"):
        lx = np.log10(np.asarray(x, dtype=float))
        ly = np.log10(np.asarray(y, dtype=float))
    ok = np.isfinite(lx) & np.isfinite(ly)
    lx, ly = lx[ok], ly[ok]
    n = int(lx.size)
    if n < 3 or np.ptp(lx) == 0:
        return None
    res = stats.linregress(lx, ly)
    half = float(stats.t.ppf(0.975, n - 2)) * float(res.stderr)
    b = float(res.slope)
    return PowerLawFit(exponent=b, exponent_ci=(b - half, b + half),
                       prefactor=10 ** float(res.intercept), r_squared=float(res.rvalue**2),
                       n=n)


def _range(v: Sequence[float], spec: str = ".3g") -> str:
    a = [x for x in v if x is not None and math.isfinite(x)]
    if not a:
        return "n/a"
    lo, hi = f"{min(a):{spec}}", f"{max(a):{spec}}"
    return lo if lo == hi else f"{lo} .. {hi}"


def verdicts(rows: Sequence[Mapping[str, Any]],
             continuum: Sequence[Mapping[str, Any]] = ()) -> list[dict[str, str]]:
    """A computed verdict on each claim of the paper, from the DEM runs' numbers.

    Parameters
    ----------
    rows : sequence of mapping
        :func:`paper_numbers` of each run (with ``name``), and ``grain_budgets`` under
        ``budgets`` where measured.
    continuum : sequence of mapping
        segen's continuum summary for each run at the same parameters and the measured
        closures (so at the same ``Pe``; keys ``M``, ``Pe``), same order, or empty.

    Returns
    -------
    list of dict
        ``claim``, ``verdict``, ``evidence``.
    """
    from scipy import stats

    n = len(rows)
    out: list[dict[str, str]] = []
    if n == 0:
        return out
    # grain budgets
    ke = [r["budgets"]["ke"] for r in rows if r.get("budgets")]
    gpe = [r["budgets"]["gpe"] for r in rows if r.get("budgets")]
    closes = sum(b["closes"] for b in ke) + sum(b["closes"] for b in gpe)
    out.append({
        "claim": "(segen's check) both grain budgets close within 3 standard errors",
        "verdict": ("holds" if ke and closes == len(ke) + len(gpe) else
                    "not measured" if not ke else f"{closes} of {len(ke) + len(gpe)}"),
        "evidence": (f"KE: residual {_range([abs(b['t_value']) for b in ke], '.2f')} "
                     f"standard errors, {_range([abs(b['relative']) for b in ke], '.1e')} "
                     "of the work in; GPE: "
                     f"{_range([abs(b['t_value']) for b in gpe], '.2f')} standard errors; "
                     f"in "
                     f"{len(ke)} run(s) with energy.txt" if ke else "no energy.txt"),
    })
    two = [r for r in rows if r["phase"]["positive_then_negative"]]
    # a run without the sign change whose GPE has not settled may not have got there
    short = [r for r in rows if not r["phase"]["positive_then_negative"]
             and r["gpe_equilibrium_strain"] is None]
    gps = [r["Psi_gps_negative"] for r in rows]
    decided = n - len(short)
    out.append({
        "claim": "two energetic phases: Psi_gpd positive, then negative; Psi_gps < 0",
        "verdict": ("not determined (no run reached its steady GPE)" if decided == 0 else
                    ("matches" if len(two) == n else
                     f"matches in {len(two)} of {decided} runs" if two else
                     "does not match")
                    + (f"; {len(short)} run(s) without the change whose GPE has not "
                       "settled: undecided" if short and decided else "")),
        "evidence": (f"the running mean of Psi_gpd (measured closures on the fields) changes "
                     f"sign from + to - in {len(two)} of {n} runs"
                     + (f", first at strain t u0/h = "
                        f"{_range([r['phase']['time'] for r in two])}, last at "
                        f"{_range([r['phase'].get('last_time') for r in two])}"
                        if two else "")
                     + _tails(rows)
                     + f"; Psi_gps < 0 in {_range([100 * g for g in gps], '.0f')} % of the "
                     "snapshots"),
    })
    # a GPE not settled by the end of its record settles later than the record's end
    pairs = [(r["ke_equilibrium_strain"], r["gpe_equilibrium_strain"],
              r.get("strain_of_record", math.nan)) for r in rows
             if r["ke_equilibrium_strain"] is not None]
    lower = [(k, g if g is not None else rec) for k, g, rec in pairs]
    ratios = [g / k for k, g in lower if k > 0 and math.isfinite(g)]
    open_ = sum(1 for _, g, _ in pairs if g is None)
    out.append({
        "claim": "the KE reaches its equilibrium much faster than the GPE",
        "verdict": ("not determined" if not pairs else
                    "matches" if all(g > k for k, g in lower) and ratios
                    and min(ratios) > 3 else
                    "partly" if all(g > k for k, g in lower) else "does not match"),
        "evidence": (f"the grains' shear-friction balance (1 %) at strain "
                     f"{_range([k for k, _ in lower])}; the small grains' GPE settles at "
                     f"{_range([g for _, g, _ in pairs if g is not None])}"
                     + (f" ({open_} run(s) not settled by the end of the record, "
                        f"strain {_range([rec for _, g, rec in pairs if g is None])})"
                        if open_ else "")
                     + (f"; ratio at least {_range(ratios)}" if ratios else "")
                     if pairs else "no KE balance within the record"),
    })
    fit = fit_power_law([r["Pe_sr"] for r in rows], [r["Ri"] for r in rows])
    if fit is None:
        usable = sum(1 for r in rows if r["Pe_sr"] > 0 and r["Ri"] > 0)  # NaN: False
        out.append({"claim": "Ri ~ Pe_sr^(-1/2)", "verdict": "not testable",
                    "evidence": f"{usable} run(s) with positive Ri and Pe_sr: a fit with a "
                                "95 % interval needs at least 3 (at distinct Pe_sr)"})
    else:
        lo, hi = fit.exponent_ci
        out.append({
            "claim": "Ri ~ Pe_sr^(-1/2)",
            "verdict": ("consistent: -1/2 inside the 95 % interval" if lo <= -0.5 <= hi
                        else "does not match: -1/2 outside the 95 % interval"),
            "evidence": f"DEM fit exponent {fit.exponent:.3g} [{lo:.3g}, {hi:.3g}], "
                        f"R^2 {fit.r_squared:.2f}, {fit.n} runs; Pe_sr = "
                        f"{_range([r['Pe_sr'] for r in rows], '.2g')}",
        })
    pe = np.array([r["Pe"] for r in rows], dtype=float)
    M = np.array([r["M"] for r in rows], dtype=float)
    ok = np.isfinite(pe) & np.isfinite(M)
    if ok.sum() < 3 or np.ptp(pe[ok]) == 0 or np.ptp(M[ok]) == 0:
        verdict, rho_s = "not testable", math.nan
    else:
        rho_s = float(stats.spearmanr(pe[ok], M[ok])[0])
        verdict = ("matches in trend (M falls as Pe grows)" if rho_s <= -0.8 else
                   "partly" if rho_s < 0 else "does not match")
    cont_M = [c.get("M") for c in continuum]
    dev = [abs(m - c) for m, c in zip(M, cont_M, strict=False) if c is not None]
    out.append({
        "claim": "M is set by Pe (monotone, from ~0.99 at Pe ~ 1 to ~0.05 at Pe ~ 1e2)",
        "verdict": verdict,
        "evidence": f"M = {_range(list(M))} over Pe = {_range(list(pe))}"
                    + (f"; Spearman rank correlation {rho_s:.2f}" if math.isfinite(rho_s)
                       else f" ({int(ok.sum())} run(s): a trend needs 3 distinct)")
                    + (f"; abs(M_DEM - M_segen) at the same parameters and Pe "
                       f"{_range(dev, '.2f')}" if dev else ""),
    })
    return out
