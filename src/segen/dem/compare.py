"""The continuum model held against a discrete-element run of the same cell.

``segen dem-compare DIR`` reads a DEM run directory (``run.json``, ``plate.txt``,
``dumps/*.dump`` or already coarse-grained ``fields.nc``), measures the closures
(:mod:`segen.dem.closures`), runs segen's shear cell for the same cell twice — with the
paper's closures and with the measured ones — and writes figures and a report
(``report.md``, ``report.html``, ``compare.json``).

The continuum counterpart (``docs/dem.md``):

* depth ``h`` = the layer's equivalent depth ``int Phi dz / Phi_b`` (steady mean;
  ``Phi_b`` the median bulk solids fraction), plate speed ``u0`` = the grains' mean
  velocity at ``z = h`` (the DEM plate slips; its own speed and the slip are reported),
  lithostatic pressure with top pressure ``P0`` (``run.json``), the DEM's ``Phi_b``,
  grain density, gravity, diameters and mean concentration, graded start,
  ``chi_mu = 0`` (the DEM's two species have the same contact friction);
* with this explicit depth the whole layer is above the yield condition when
  ``P0/W >~ 1`` at ``I ~ 0.1``, so segen's lithostatic mode reaches steady state (the
  base of the mu0-derived depth sits exactly at yield and creeps, ``docs/model.md``).

Compared (all nondimensional with ``h``, ``u0``, ``rho Phi_b g h^2``): the steady
velocity profile, ``phi(z, t)``, the centre-of-mass separation of the species
``(z_l - z_s)/h`` against strain ``t u0/h``, the segregation time (first time the
separation completes ``1 - 1/e`` of its change), the steady degree of mixing ``M``,
and the energetics: ``E_gp(t)``; on the DEM fields the measured conversion
``Psi_q = rho g int Phi q_s,z dz`` (which the closures model as ``Psi_gps - Psi_gpd``)
and the convection ``Psi_c = rho g int Phi phi_s w dz``, whose sum must equal
``dE_gp/dt`` (``Sigma_gp = 0``: the walls are closed), and the closure terms
``Psi_gps``, ``Psi_gpd`` evaluated on the DEM fields; every one of these terms is
:func:`segen.budget`'s (:func:`gp_terms`), with the closures evaluated by
:mod:`segen.laws` (:func:`with_closures`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray
from scipy.integrate import trapezoid

from segen.core.errors import InputError
from segen.core.io import save_figure_file
from segen.core.markdown import markdown_to_html
from segen.dem.closures import PAPER_CLOSURES, PAPER_FRICTION, MeasuredClosures, measure_closures

__all__ = [
    "DemCell",
    "dem_cell",
    "with_closures",
    "gp_terms",
    "budget_closure",
    "separation",
    "segregation_time",
    "degree_of_mixing",
    "continuum_parameters",
    "compare_run",
]

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]


# --- the DEM cell as the continuum sees it --------------------------------------------
@dataclass(frozen=True)
class DemCell:
    """The DEM cell's numbers that define its continuum counterpart (SI).

    Attributes
    ----------
    depth : float
        Equivalent depth ``int Phi dz / Phi_b`` [m].
    top_velocity : float
        Grains' mean velocity at ``z = depth`` [m s-1].
    plate_velocity : float or None
        The plate's mean velocity (``plate.txt``) [m s-1].
    top_pressure : float
        ``P0`` [Pa].
    solids_fraction : float
        Bulk solids fraction ``Phi_b`` [1].
    phi_mean : float
        Mean small-grain concentration [1].
    weight : float
        Layer weight per area ``rho Phi_b g h`` [Pa].
    """

    depth: float
    top_velocity: float
    plate_velocity: float | None
    top_pressure: float
    solids_fraction: float
    phi_mean: float
    weight: float
    d_l: float
    size_ratio: float
    grain_density: float
    gravity: float

    @property
    def slip(self) -> float | None:
        """``1 - top_velocity / plate_velocity`` [1]."""
        if not self.plate_velocity:
            return None
        return 1.0 - self.top_velocity / self.plate_velocity


def _steady(ds: xr.Dataset, start: float) -> xr.Dataset:
    k0 = min(int(start * ds.sizes["time"]), ds.sizes["time"] - 1)
    return ds.isel(time=slice(k0, None))


def _bulk_fraction(ds: xr.Dataset) -> float:
    Phi = ds.solids_fraction.values
    return float(np.nanmedian(Phi[Phi > 0.3 * np.nanmax(Phi)]))


def read_plate(path: str | Path) -> dict[str, FloatArray]:
    """Columns of ``plate.txt`` (a header line naming them, then numbers)."""
    try:
        with open(path) as fh:
            header = fh.readline().lstrip("#").split()
            data = np.loadtxt(fh, ndmin=2)
    except FileNotFoundError:
        raise InputError(f"{path} not found") from None
    except ValueError as e:
        raise InputError(f"{path}: {e}") from None
    if data.shape[1] != len(header):
        raise InputError(f"{path}: {data.shape[1]} columns but the header names {len(header)}")
    return {h: data[:, k] for k, h in enumerate(header)}


#: What the comparison reads of the coarse-grained fields (``segen coarse-grain``).
DEM_FIELDS = ("solids_fraction", "phi_s", "u", "w", "p", "T_xz")
DEM_ATTRS = ("grain_density", "gravity", "d_l", "size_ratio")


def _check_dem_fields(ds: xr.Dataset) -> None:
    """Refuse fields that are not a coarse-grained DEM run's, naming what is missing.

    A file of another kind (a ``segen run -o`` file, a 2-D field) would otherwise fail
    deep in the comparison, as if the computation had failed.
    """
    if "p" not in ds:
        raise InputError("the fields have no stress: the comparison needs p and T_xz")
    for dim in ("time", "z"):
        if dim not in ds.dims:
            raise InputError(f"the fields have no {dim!r} dimension: not the fields of a DEM "
                             "run (segen coarse-grain writes time x z profiles)")
    for name in DEM_FIELDS:
        if name not in ds:
            raise InputError(f"the fields lack {name!r}: not the fields of a DEM run "
                             f"(needed: {', '.join(DEM_FIELDS)})")
        if set(ds[name].dims) != {"time", "z"}:
            raise InputError(f"{name!r} has dimensions {ds[name].dims}; the comparison takes "
                             "profiles (time, z), as segen coarse-grain writes by default")
    for name in DEM_ATTRS:
        if name not in ds.attrs:
            raise InputError(f"the fields lack the attribute {name!r} (written by segen "
                             "coarse-grain)")
    if ds.sizes["time"] < 2:
        raise InputError(f"the fields hold {ds.sizes['time']} time(s); the comparison "
                         "needs a record (at least 2 output times)")


def dem_cell(ds: xr.Dataset, run: Mapping[str, Any], plate: Mapping[str, FloatArray] | None,
             *, start: float = 0.5) -> DemCell:
    """The continuum-relevant numbers of a DEM run from its fields and ``run.json``.

    See :class:`DemCell`. ``P0`` is ``run["P0"]`` in the run's stress unit, converted
    with the fields' ``si_stress_scale``.
    """
    st = _steady(ds, start).mean("time", keep_attrs=True)
    z = st.z.values
    Phi_b = _bulk_fraction(ds)
    h = float(trapezoid(st.solids_fraction.values, z) / Phi_b)
    u_top = float(np.interp(h, z, st.u.values))
    Phi, phi = st.solids_fraction.values, st.phi_s.values
    phi_mean = float(trapezoid(Phi * phi, z) / trapezoid(Phi, z))
    scale_v = float(ds.attrs.get("si_velocity_scale", 1.0))
    plate_u = None
    if plate is not None and "vx_plate" in plate:
        plate_u = float(np.mean(plate["vx_plate"])) * scale_v
    try:
        P0 = float(run["P0"]) * float(ds.attrs.get("si_stress_scale", 1.0))
    except KeyError:
        raise InputError("run.json lacks 'P0' (the plate pressure)") from None
    rho, g = float(ds.attrs["grain_density"]), float(ds.attrs["gravity"])
    return DemCell(depth=h, top_velocity=u_top, plate_velocity=plate_u, top_pressure=P0,
                   solids_fraction=Phi_b, phi_mean=phi_mean, weight=rho * Phi_b * g * h,
                   d_l=float(ds.attrs["d_l"]), size_ratio=float(ds.attrs["size_ratio"]),
                   grain_density=rho, gravity=g)


# --- diagnostics of the DEM fields ----------------------------------------------------
def with_closures(ds: xr.Dataset, closures: Mapping[str, float]) -> xr.Dataset:
    """The fields with the segregation velocity and diffusivity of ``closures`` [SI].

    ``f_sl`` of Trewhela et al. (2021) (paper eq. ``fsl``) and ``D_sl`` of Utter &
    Behringer (2004) with the constants ``cA``, ``cB``, ``cE``, evaluated by segen's laws
    (:mod:`segen.laws.segregation`) at the fields' local state
    (:func:`segen.dem.closures.local_state`: ``gammadot = du/dz``, ``dbar``), the state
    the closures are measured at; ``f_sl = 0`` where ``p = 0`` and both are 0 at a node
    without grains. :func:`segen.budget`
    takes them as given fields.
    """
    from segen.dem.closures import local_state
    from segen.laws.segregation import (
        diffusivity_utter_behringer2004,
        segregation_velocity_trewhela2021,
    )

    st = local_state(ds)
    dims = ds.phi_s.dims
    with np.errstate(invalid="ignore", divide="ignore"):
        f = segregation_velocity_trewhela2021(
            st["gammadot"], st["dbar"], ds.p.values, ds.phi_s.values,
            size_ratio=float(ds.attrs["size_ratio"]), cB=closures["cB"], cE=closures["cE"],
            grain_density=float(ds.attrs["grain_density"]), gravity=float(ds.attrs["gravity"]))
    D = diffusivity_utter_behringer2004(st["gammadot"], st["dbar"], cA=closures["cA"])
    # a node without grains has no shear rate or mean diameter (NaN): no flux there, as
    # segen.budget's terms weigh every node by its solids fraction, which is 0
    return ds.assign(
        f_sl=(dims, np.where(np.isfinite(f), f, 0.0), {"units": "m s-1"}),
        D_sl=(dims, np.where(np.isfinite(D), D, 0.0), {"units": "m2 s-1"}))


def gp_terms(ds: xr.Dataset, closures: Mapping[str, float] | None = None
             ) -> dict[str, FloatArray]:
    """The small grains' GPE terms of :func:`segen.budget` on DEM fields, per time [SI].

    ``E_gp`` [J m-2], ``Psi_c``, the measured conversion ``Psi_gp_measured`` (whose sum
    with ``Psi_c`` is ``dE_gp/dt`` for closed walls, paper eq. ``Egp`` with
    ``Sigma_gp = 0``) and the closures' split of it, ``Psi_gps`` and ``Psi_gpd``
    [W m-2]: with ``closures`` (``cA``, ``cB``, ``cE``) those of :func:`with_closures`,
    otherwise segen's own at ``gammadot = 2 |D|`` (``docs/budget.md``).
    """
    from segen.energy.field_budget import budget

    fields = ds if closures is None else with_closures(ds, closures)
    r = budget(fields, species="s")
    return {k: np.asarray(r[k].values, dtype=float)
            for k in ("E_gp", "Sigma_gp", "Psi_c", "Psi_gps", "Psi_gpd", "Psi_gp_measured")
            if k in r}


def _sum_with_error(r: FloatArray) -> tuple[float, float]:
    """``sum r_k`` and its standard error ``sqrt(n (c0 + 2 max(c1, 0)))``.

    ``c0`` and ``c1`` are the variance and lag-1 autocovariance of the ``r_k``:
    neighbouring intervals share a rate sample, so the ``r_k`` are correlated at lag 1,
    ``Var(sum r) = n (c0 + 2 c1)``; a negative ``c1`` is not trusted (conservative).
    NaN with fewer than three intervals.
    """
    n = r.size
    if n > 2:
        dr = r - r.mean()
        c0 = float(np.mean(dr * dr)) * n / (n - 1)
        c1 = float(np.mean(dr[1:] * dr[:-1]))
        se = float(np.sqrt(n * (c0 + 2 * max(c1, 0.0))))
    else:
        se = math.nan
    return float(r.sum()), se


def budget_closure(t: FloatArray, E: FloatArray, rate: FloatArray) -> dict[str, float]:
    """How well ``dE/dt = rate`` holds over a record, against its sampling error.

    Per interval ``r_k = E_{k+1} - E_k - (t_{k+1} - t_k)(rate_k + rate_{k+1})/2``; the
    residual is ``sum r_k`` and its standard error ``sqrt(n (c0 + 2 max(c1, 0)))``, with
    ``c0``, ``c1`` the variance and lag-1 autocovariance of the ``r_k`` (neighbouring
    intervals share a rate sample): a budget that closes has a residual of a few
    standard errors at most; a missing or wrong term shows as a residual that grows like
    ``n`` instead of ``sqrt(n)``.

    Returns
    -------
    dict
        ``residual`` [E units], ``standard_error``, ``t_value`` (their ratio),
        ``relative`` (residual over ``int |rate| dt``), ``change`` (``E_end - E_0``),
        ``n``.
    """
    r = np.diff(E) - np.diff(t) * 0.5 * (rate[1:] + rate[:-1])
    n = r.size
    res, se = _sum_with_error(r)
    scale = float(trapezoid(np.abs(rate), t))
    return {"residual": res, "standard_error": se,
            "t_value": res / se if se > 0 else math.nan,
            "relative": res / scale if scale > 0 else math.nan,
            "change": float(E[-1] - E[0]), "n": int(n)}


def separation(z: FloatArray, phi: FloatArray, weight: FloatArray | None = None) -> FloatArray:
    """Centre-of-mass separation ``z_l - z_s`` of the species, on (..., z) [units of z].

    ``z_s = int w phi z / int w phi``, ``z_l`` likewise with ``1 - phi``; ``w`` the solids
    fraction (1 for the continuum).
    """
    w = np.ones_like(phi) if weight is None else np.nan_to_num(weight)
    ph = np.nan_to_num(phi)
    zs = trapezoid(w * ph * z, z, axis=-1) / trapezoid(w * ph, z, axis=-1)
    zl = trapezoid(w * (1 - ph) * z, z, axis=-1) / trapezoid(w * (1 - ph), z, axis=-1)
    return np.asarray(zl - zs)


def segregation_time(t: FloatArray, s: FloatArray, final: float | None = None) -> float:
    """First time the separation completes ``1 - 1/e`` of its change from ``s[0]``.

    ``final`` defaults to the mean of the last fifth of the record. NaN if never reached.
    """
    s0 = float(s[0])
    s_end = float(np.mean(s[-max(1, s.size // 5):])) if final is None else final
    target = s0 + (1 - math.exp(-1)) * (s_end - s0)
    sign = 1.0 if s_end >= s0 else -1.0
    hit = np.nonzero(sign * (s - target) >= 0)[0]
    if hit.size == 0:
        return math.nan
    k = int(hit[0])
    if k == 0:
        return float(t[0])
    w = (target - s[k - 1]) / (s[k] - s[k - 1])
    return float(t[k - 1] + w * (t[k] - t[k - 1]))


def weighted_rms(error: FloatArray, weight: FloatArray) -> float:
    """``sqrt(sum w e^2 / sum w)`` over the finite entries of ``error`` [unit of error].

    ``weight`` (the solids fraction over its bulk value, per height) broadcasts against
    ``error`` (times, heights); an entry where the DEM has no value (NaN) is left out of
    both sums, so that it neither counts as agreement nor dilutes the mean.
    """
    e = np.asarray(error, dtype=np.float64)
    w = np.broadcast_to(np.asarray(weight, dtype=np.float64), e.shape)
    ok = np.isfinite(e) & np.isfinite(w)
    total = float(np.sum(w[ok]))
    if not total > 0:
        return math.nan
    return math.sqrt(float(np.sum(w[ok] * e[ok] ** 2)) / total)


def degree_of_mixing(z: FloatArray, phi: FloatArray, weight: FloatArray | None = None) -> float:
    """``M = 1 - var(phi) / (phibar (1 - phibar))`` over the layer (``docs/model.md``)."""
    w = np.ones_like(phi) if weight is None else np.nan_to_num(weight)
    ph = np.nan_to_num(phi)
    W = trapezoid(w, z)
    mean = trapezoid(w * ph, z) / W
    var = trapezoid(w * (ph - mean) ** 2, z) / W
    return float(1 - var / (mean * (1 - mean)))


# --- the continuum counterpart --------------------------------------------------------
def continuum_parameters(cell: DemCell, closures: Mapping[str, float] | None = None,
                         friction: Mapping[str, float] | None = None) -> Any:
    """segen's :class:`~segen.laws.parameters.Parameters` for the DEM cell.

    Lithostatic pressure with top pressure ``P0``, the explicit depth, the grains'
    top velocity; closures and (mu1, mu2, I0) of Jop's mu(I) default to the paper's.
    """
    from segen.laws.parameters import paper_parameters

    c = dict(PAPER_CLOSURES if closures is None else closures)
    fr = dict(PAPER_FRICTION if friction is None else friction)
    return paper_parameters(
        mu0=0.8, size_ratio=cell.size_ratio, d_large=cell.d_l,
        grain_density=cell.grain_density, solids_fraction=cell.solids_fraction,
        chi_mu=0.0, gravity=cell.gravity, cA=c["cA"], cB=c["cB"], cE=c["cE"],
        mu1=fr["mu1"], mu2=fr["mu2"], I0=fr["I0"],
        p0=cell.top_pressure, u0=cell.top_velocity, phi_mean=cell.phi_mean,
        depth=cell.depth, pressure="lithostatic")


def _continuum(prm: Any, n_cells: int, max_wall_time: float) -> xr.Dataset:
    from segen.cell.simulation import simulate

    return simulate(prm, n_cells=n_cells, max_wall_time=max_wall_time)


# --- figures and report ---------------------------------------------------------------
def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{spec}}"


@dataclass
class _Series:
    label: str
    strain: FloatArray  # t u0 / h
    z: FloatArray  # z / h
    phi: FloatArray  # (time, z)
    u: FloatArray  # u / u0, (time, z)
    weight: FloatArray | None
    E_gp: FloatArray  # / (rho Phi_b g h^2)
    psi_q: FloatArray | None  # measured or model conversion / (rho Phi_b g h u0)


def compare_run(
    run_dir: str | Path,
    out: str | Path | None = None,
    *,
    fields: xr.Dataset | None = None,
    start: float = 0.5,
    n_cells: int = 100,
    max_wall_time: float = 600.0,
) -> dict[str, Any]:
    """Compare a DEM run with segen's continuum runs; write figures and a report.

    Parameters
    ----------
    run_dir : path
        DEM run directory (``run.json``, ``plate.txt``, ``fields.nc`` or ``dumps/``).
    out : path, optional
        Output directory (default ``run_dir/compare``).
    fields : xarray.Dataset, optional
        Coarse-grained fields (default ``run_dir/fields.nc`` or ``out/fields.nc``, else
        the dumps are coarse-grained with the defaults and written to ``out/fields.nc``).
    start : float
        Fraction of the DEM record before its steady window [1].
    n_cells : int
        Cells of the continuum runs.
    max_wall_time : float
        Wall-clock limit of each continuum run [s].

    Returns
    -------
    dict
        The numbers of the report (also written as ``compare.json``).
    """
    from segen.core.io import atomic_write_text, save
    from segen.dem.coarse import coarse_grain_dumps, read_run_info

    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "compare"
    # the input is checked before any folder is made
    if not run_dir.is_dir():
        raise InputError(f"DEM run folder {str(run_dir)!r} not found")
    if out.exists() and not out.is_dir():
        raise InputError(f"output {str(out)!r} exists and is not a folder")
    run = read_run_info(run_dir / "run.json")
    plate = read_plate(run_dir / "plate.txt") if (run_dir / "plate.txt").exists() else None
    found = [f for f in (run_dir / "fields.nc", out / "fields.nc") if f.exists()]
    dumps = sorted((run_dir / "dumps").glob("*.dump"))
    if fields is None and not found and not dumps:
        raise InputError(f"{run_dir}: neither fields.nc nor dumps/*.dump")
    # a run folder given as '.' is named by its real name in the report
    run_name = run_dir.resolve().name
    if fields is None:
        if found:
            from segen.core.io import load

            fields = load(found[0])
        else:
            log.info("coarse-graining %d dump file(s)", len(dumps))
            fields = coarse_grain_dumps(dumps, run=run)  # one snapshot at a time
            save(fields, out / "fields.nc")
    ds = fields
    _check_dem_fields(ds)
    out.mkdir(parents=True, exist_ok=True)  # once the input is known good: no empty folder
    cell = dem_cell(ds, run, plate, start=start)
    measured = measure_closures(ds, start=start)
    h, u0 = cell.depth, cell.top_velocity
    Phi_b = cell.solids_fraction
    e_scale = cell.grain_density * Phi_b * cell.gravity * h**2
    r_scale = e_scale * u0 / h

    # DEM diagnostics
    z = ds.z.values
    t = ds.time.values
    strain = t * u0 / h
    in_layer = z <= h
    Phi = ds.solids_fraction.values
    phi = ds.phi_s.values
    paper_c = dict(PAPER_CLOSURES)
    cal_c = {"cA": measured.cA.value, "cB": measured.cB.value, "cE": measured.cE.value}
    # segen.budget on the DEM fields (docs/budget.md): the GPE terms with the measured
    # (else the paper's) closures and with the paper's at the fields' local state, and
    # with segen's own closures at gammadot = 2 |D|; the closure test on the last
    bud = gp_terms(ds, cal_c if all(map(math.isfinite, cal_c.values())) else paper_c)
    bud_paper = gp_terms(ds, paper_c)
    sbv = gp_terms(ds)
    closure = budget_closure(t, sbv["E_gp"], sbv["Psi_c"] + sbv["Psi_gp_measured"])
    # The sharper form: the small grains' GPE relative to phibar times the mixture's,
    # which removes most of the whole layer's coherent vertical motion from the rates.
    rho_g = cell.grain_density * cell.gravity
    E_mix = rho_g * trapezoid(np.nan_to_num(ds.solids_fraction.values) * z, z, axis=-1)
    R_mix = rho_g * trapezoid(np.nan_to_num(ds.solids_fraction.values * ds.w.values), z,
                              axis=-1)
    pm = cell.phi_mean
    closure_rel = budget_closure(t, sbv["E_gp"] - pm * E_mix,
                                 sbv["Psi_c"] + sbv["Psi_gp_measured"] - pm * R_mix)
    closure_particles = _particle_closure(run_dir, run, pm)
    segen_budget_steady = {
        k: float(np.mean(_steady_arr(v, start)) / (e_scale if k == "E_gp" else r_scale))
        for k, v in sbv.items()}
    dem = _Series("DEM", strain, z / h, phi, ds.u.values / u0, Phi / Phi_b,
                  bud["E_gp"] / e_scale, bud["Psi_gp_measured"] / r_scale)
    sep_dem = separation(z, phi, Phi) / h

    # continuum runs
    runs: dict[str, xr.Dataset] = {}
    notes: list[str] = []
    variants = {"paper closures": (paper_c, dict(PAPER_FRICTION))}
    fr = {"mu1": measured.mu1.value, "mu2": measured.mu2.value, "I0": measured.I0}
    ok_cal = (all(math.isfinite(v) for v in (*cal_c.values(), *fr.values()))
              and cal_c["cA"] > 0 and cal_c["cB"] >= 0 and fr["mu2"] > fr["mu1"] > 0)
    if ok_cal:
        if cal_c["cE"] < 0:
            notes.append(f"The measured cE ({cal_c['cE']:.3g}) is negative; the calibrated "
                         "continuum run uses cE = 0 (segen's closures need cE >= 0).")
        cal_c["cE"] = max(cal_c["cE"], 0.0)
        variants["calibrated closures"] = (cal_c, fr)
    else:
        notes.append("The calibrated closures are not usable for a continuum run "
                     f"(cA {cal_c['cA']:.3g}, cB {cal_c['cB']:.3g}, cE {cal_c['cE']:.3g}, "
                     f"mu1 {fr['mu1']:.3g}, mu2 {fr['mu2']:.3g}); only the paper's are run.")
    for name, (c, f) in variants.items():
        prm = continuum_parameters(cell, c, f)
        log.info("continuum run with the %s", name)
        runs[name] = _continuum(prm, n_cells, max_wall_time)

    # numbers
    st = _steady(ds, start).mean("time")
    u_dem = st.u.values / u0
    phi_dem = st.phi_s.values
    w_dem = st.solids_fraction.values / Phi_b
    M_dem = degree_of_mixing(z[in_layer] / h, phi_dem[in_layer], w_dem[in_layer])
    t_seg_dem = segregation_time(strain, sep_dem)
    # Is the DEM steady? The separation's linear drift over the steady window against
    # its change over the whole record (a tenth or less: steady).
    k0 = min(int(start * strain.size), strain.size - 2)
    slope = float(np.polyfit(strain[k0:], sep_dem[k0:], 1)[0])
    drift = slope * float(strain[-1] - strain[k0])
    change = float(np.mean(sep_dem[k0:]) - sep_dem[0])
    result: dict[str, Any] = {
        "run": run_name,
        "cell": {"depth_m": h, "depth_d_l": h / cell.d_l, "top_velocity_m_s": u0,
                 "plate_velocity_m_s": cell.plate_velocity, "slip": cell.slip,
                 "P0_Pa": cell.top_pressure, "P0_over_W": cell.top_pressure / cell.weight,
                 "solids_fraction": Phi_b, "phi_mean": cell.phi_mean,
                 "size_ratio": cell.size_ratio, "strain_of_record": float(strain[-1])},
        "closures": measured.as_dict(),
        "dem": {"M": M_dem, "segregation_strain": t_seg_dem,
                "E_gp_start": float(dem.E_gp[0]),
                "separation_drift": drift, "separation_change": change,
                "steady": bool(abs(drift) <= 0.1 * abs(change)),
                "separation_end": float(np.mean(sep_dem[-max(1, sep_dem.size // 5):])),
                "budget_closure": closure,
                "budget_closure_relative": closure_rel,
                "budget_closure_relative_particles": closure_particles,
                "segen_budget_steady": segen_budget_steady,
                "Psi_q_steady": float(np.mean(_steady_arr(bud["Psi_gp_measured"], start))
                                      / r_scale),
                "Psi_gps_minus_Psi_gpd_steady_calibrated": float(np.mean(_steady_arr(
                    bud.get("Psi_gps", np.nan) - bud.get("Psi_gpd", np.nan), start)) / r_scale),
                "Psi_gps_steady_paper": float(np.mean(_steady_arr(bud_paper["Psi_gps"], start))
                                              / r_scale),
                "Psi_gpd_steady_paper": float(np.mean(_steady_arr(bud_paper["Psi_gpd"], start))
                                              / r_scale)},
        "continuum": {},
        "notes": notes,
    }
    series = [dem]
    for name, cds in runs.items():
        s = json.loads(cds.attrs["summary"])
        th = cds.time.values
        zc = cds.zh.values
        sep_c = separation(zc, cds.phi.values)
        t_seg_c = segregation_time(th, sep_c, final=float(sep_c[-1]))
        u_c = np.interp(z[in_layer] / h, zc, cds.u.values[-1] / u0)
        phi_c = np.interp(z[in_layer] / h, zc, cds.phi.values[-1])
        # phi(z, t) on the DEM's times and nodes
        k = np.clip(np.searchsorted(th, strain), 1, th.size - 1)
        a = np.clip((strain - th[k - 1]) / (th[k] - th[k - 1]), 0, 1)
        phi_ct = (1 - a)[:, None] * cds.phi.values[k - 1] + a[:, None] * cds.phi.values[k]
        phi_ct = np.array([np.interp(z[in_layer] / h, zc, row) for row in phi_ct])
        sep_ct = np.interp(strain, th, sep_c)
        E_ct = np.interp(strain, th, cds.E_gp.values)
        wl = w_dem[in_layer]
        result["continuum"][name] = {
            "status": s.get("status"), "steady_strain": s.get("t_end"),
            "M": s.get("M"), "segregation_strain": t_seg_c,
            "segregation_time_ratio_dem_over_continuum": t_seg_dem / t_seg_c
            if t_seg_c and math.isfinite(t_seg_c) else math.nan,
            "rms_u": float(np.sqrt(np.average((u_dem[in_layer] - u_c) ** 2, weights=wl))),
            "rms_phi_steady": float(np.sqrt(np.average((phi_dem[in_layer] - phi_c) ** 2,
                                                       weights=wl))),
            "rms_phi_space_time": weighted_rms(phi[:, in_layer] - phi_ct, wl),
            "rms_separation": float(np.sqrt(np.mean((sep_dem - sep_ct) ** 2))),
            "rms_E_gp": float(np.sqrt(np.mean((dem.E_gp - E_ct) ** 2))),
            "E_gp_steady": s.get("E_gp"),
            "E_gp_start": float(cds.E_gp.values[0]),
            "Psi_gps_steady": float(cds.Psi_gps.values[-1]),
            "Psi_gpd_steady": float(cds.Psi_gpd.values[-1]),
        }
        series.append(_Series(name, th, zc, cds.phi.values, cds.u.values / u0, None,
                              cds.E_gp.values, (cds.Psi_gps - cds.Psi_gpd).values))
    figs = _figures(out, ds, dem, series, sep_dem, u_dem, phi_dem, w_dem, in_layer, h,
                    measured, bud, bud_paper, e_scale, r_scale)
    text = _report_text(result, cell, measured, figs)
    atomic_write_text(out / "report.md", text)
    title = f"DEM comparison: {run_name}"
    atomic_write_text(out / "report.html", markdown_to_html(text, title))
    atomic_write_text(out / "compare.json", json.dumps(result, indent=2, default=_json))
    for name, cds in runs.items():
        save(cds, out / f"continuum_{name.split()[0]}.nc")
    return result


def _particle_closure(run_dir: Path, run: Mapping[str, Any], phi_mean: float
                      ) -> dict[str, float] | None:
    """The relative GPE budget test on the grains themselves (no kernel), if dumps exist.

    ``E = sum_small V z - phibar sum V z`` against ``sum_small V w - phibar sum V w``:
    the same test without coarse-graining, to tell its errors from the dump's own.
    """
    from segen.dem.coarse import small_species
    from segen.dem.dump import read_dump

    dumps = sorted((run_dir / "dumps").glob("*.dump"))
    if not dumps:
        return None
    snaps = read_dump(dumps)
    small = small_species(snaps[0], run.get("small_types"))
    d = snaps[0]["diameter"] if snaps[0].has("diameter") else 2 * snaps[0]["radius"]
    V = math.pi / 6 * d**3
    E = np.array([np.sum(V[small] * s["z"][small]) - phi_mean * np.sum(V * s["z"])
                  for s in snaps])
    R = np.array([np.sum(V[small] * s["vz"][small]) - phi_mean * np.sum(V * s["vz"])
                  for s in snaps])
    t = np.array([s.timestep for s in snaps], dtype=float) * float(run.get("timestep", 1.0))
    return budget_closure(t, E, R)


def _interval(e: Any) -> str:
    return f"{_fmt(e.value)} [{_fmt(e.low)}, {_fmt(e.high)}]"


def _json(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _steady_arr(a: Any, start: float) -> FloatArray:
    a = np.atleast_1d(np.asarray(a, dtype=float))
    return a[min(int(start * a.size), a.size - 1):]


def _figures(out: Path, ds: xr.Dataset, dem: _Series, series: list[_Series],
             sep_dem: FloatArray, u_dem: FloatArray, phi_dem: FloatArray, w_dem: FloatArray,
             in_layer: NDArray[np.bool_], h: float, measured: MeasuredClosures,
             bud: dict[str, FloatArray], bud_paper: dict[str, FloatArray], e_scale: float,
             r_scale: float) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from segen.laws.parameters import Rheology
    from segen.laws.rheology import friction

    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    files: dict[str, str] = {}
    zl = dem.z[in_layer]
    colours = {"DEM": "k", "paper closures": "C0", "calibrated closures": "C3"}

    # steady profiles
    fig, ax = plt.subplots(1, 2, figsize=(8, 4), sharey=True)
    ax[0].plot(u_dem[in_layer], zl, "k.-", label="DEM")
    ax[1].plot(phi_dem[in_layer], zl, "k.-", label="DEM")
    for s in series[1:]:
        ax[0].plot(s.u[-1], s.z, color=colours.get(s.label), label=f"segen, {s.label}")
        ax[1].plot(s.phi[-1], s.z, color=colours.get(s.label), label=f"segen, {s.label}")
    ax[0].set(xlabel="u / u0", ylabel="z / h", title="velocity: DEM late record, segen steady")
    ax[1].set(xlabel="phi_s", title="concentration: DEM late record, segen steady")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure_file(fig, figdir / "steady_profiles.png", dpi=120)
    plt.close(fig)
    files["steady_profiles"] = "figures/steady_profiles.png"

    # phi(z, t) space-time, over the DEM's strain range
    smax = float(dem.strain[-1])
    fig, axs = plt.subplots(1, len(series), figsize=(3.4 * len(series) + 1, 3.6),
                            sharey=True, layout="constrained")
    for ax_, s in zip(np.atleast_1d(axs), series, strict=True):
        keep = s.strain <= smax * 1.0001
        zz = s.z[in_layer] if s is dem else s.z
        ph = s.phi[keep][:, in_layer] if s is dem else s.phi[keep]
        m = ax_.pcolormesh(s.strain[keep], zz, ph.T, vmin=0, vmax=1, cmap="viridis",
                           shading="auto")
        # the same window for all panels: the DEM record, the whole depth
        ax_.set(xlabel="strain t u0/h", title=s.label, xlim=(0, smax), ylim=(0, 1))
    np.atleast_1d(axs)[0].set_ylabel("z / h")
    fig.colorbar(m, ax=axs, label="phi_s")
    save_figure_file(fig, figdir / "phi_space_time.png", dpi=120)
    plt.close(fig)
    files["phi_space_time"] = "figures/phi_space_time.png"

    # separation against strain
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(dem.strain, sep_dem, "k.", ms=3, label="DEM")
    for s in series[1:]:
        keep = s.strain <= smax * 1.5
        ax.plot(s.strain[keep], separation(s.z, s.phi[keep]), color=colours.get(s.label),
                label=f"segen, {s.label}")
    ax.set(xlabel="strain t u0/h", ylabel="(z_l - z_s) / h",
           title="centre-of-mass separation of the species")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_file(fig, figdir / "separation.png", dpi=120)
    plt.close(fig)
    files["separation"] = "figures/separation.png"

    # energetics
    fig, ax = plt.subplots(1, 2, figsize=(10, 5))
    ax[0].plot(dem.strain, dem.E_gp, "k.", ms=3, label="DEM")
    for s in series[1:]:
        keep = s.strain <= smax * 1.5
        ax[0].plot(s.strain[keep], s.E_gp[keep], color=colours.get(s.label),
                   label=f"segen, {s.label}")
    ax[0].set(xlabel="strain t u0/h", ylabel="E_gp / (rho Phi g h^2)", title="GPE of the "
              "small grains")
    ax[0].legend(fontsize=8)
    ax[1].plot(dem.strain, bud["Psi_gp_measured"] / r_scale, ".", color="0.6", ms=3,
               label="DEM measured Psi_q (flux), each snapshot")
    n_avg = max(1, min(11, dem.strain.size // 5))
    if n_avg > 1:
        kern = np.ones(n_avg) / n_avg
        ax[1].plot(np.convolve(dem.strain, kern, "valid"),
                   np.convolve(bud["Psi_gp_measured"] / r_scale, kern, "valid"), "k-",
                   label=f"DEM measured Psi_q, running mean of {n_avg}")
    if "Psi_gps" in bud:
        ax[1].plot(dem.strain, (bud["Psi_gps"] - bud["Psi_gpd"]) / r_scale, "C3-", lw=1,
                   label="DEM fields, calibrated closures: Psi_gps - Psi_gpd")
    ax[1].plot(dem.strain, (bud_paper["Psi_gps"] - bud_paper["Psi_gpd"]) / r_scale, "C0-",
               lw=1, label="DEM fields, paper closures: Psi_gps - Psi_gpd")
    for s in series[1:]:
        keep = s.strain <= smax
        if s.psi_q is not None:
            ax[1].plot(s.strain[keep], s.psi_q[keep], "--", color=colours.get(s.label),
                       label=f"segen, {s.label}")
    ax[1].set(xlabel="strain t u0/h", ylabel="rate / (rho Phi g h u0)",
              title="GPE conversion by segregation and diffusion")
    # below the axes: the snapshot scatter fills the whole panel
    ax[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.tight_layout()
    save_figure_file(fig, figdir / "energetics.png", dpi=120)
    plt.close(fig)
    files["energetics"] = "figures/energetics.png"

    # rheology
    fig, ax = plt.subplots(figsize=(5.5, 4))
    I = np.asarray(measured.points.get("I", []))
    mu = np.asarray(measured.points.get("mu", []))
    ax.plot(I, mu, "k.", label="DEM (steady, block means)")
    if I.size:
        Ig = np.geomspace(max(I.min() / 2, 1e-4), I.max() * 2, 100)
        ax.plot(Ig, friction(Ig, Rheology()), "C0", label="paper mu(I) (glass, 143 um)")
        if math.isfinite(measured.mu1.value):
            ax.plot(Ig, measured.mu1.value + (measured.mu2.value - measured.mu1.value) * Ig
                    / (Ig + measured.I0), "C3", label="fit, I0 fixed")
        ax.set_xscale("log")
        # plain decimal labels at a few values (the default minor labels overlap)
        from matplotlib.ticker import FixedLocator, NullFormatter, StrMethodFormatter

        ticks = [v for v in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
                 if Ig[0] <= v <= Ig[-1]]
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_major_formatter(StrMethodFormatter("{x:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set(xlabel="I", ylabel="mu = T_xz / p", title="rheology")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_file(fig, figdir / "rheology.png", dpi=120)
    plt.close(fig)
    files["rheology"] = "figures/rheology.png"
    return files


def _joint_text(m: MeasuredClosures) -> str:
    j = m.joint_fit
    jb, je = j.get("cB", {}), j.get("cE", {})

    def iv(d: Mapping[str, Any]) -> str:
        return (f"{_fmt(d.get('value'))} [{_fmt(d.get('low'))}, {_fmt(d.get('high'))}]"
                if d else "n/a")

    return ("cB and cE fitted together give cB " + iv(jb) + " and cE " + iv(je)
            + f": their two regressors are correlated to "
            f"{_fmt(j.get('regressor_correlation'), '.3f')} over the layer, so the flux "
            "hardly tells cB from cB cE, and a cE whose interval reaches zero or below is "
            "not a usable closure (S(phi) needs cE >= 0). cE is therefore held at the "
            "paper's value and cB fitted alone; the calibrated continuum run uses these.")


def _report_text(r: dict[str, Any], cell: DemCell, m: MeasuredClosures,
                 figs: dict[str, str]) -> str:
    c = r["cell"]
    cont = r["continuum"]
    b = r["dem"]["budget_closure"]
    br = r["dem"]["budget_closure_relative"]
    bp = r["dem"]["budget_closure_relative_particles"]
    strength_rel = br["standard_error"] / abs(br["change"]) if br["change"] else math.inf
    verdict_rel = ("closes within its sampling error" if abs(br["t_value"]) <= 2
                   else "does NOT close within two standard errors")
    strength = (b["standard_error"] / abs(b["change"]) if b["change"] else math.inf)
    verdict = ("closes within its sampling error (|residual| <= 2 standard errors)"
               if abs(b["t_value"]) <= 2 else "does NOT close within two standard errors")
    steady_text = (
        "The DEM separation is steady over the last part of the record (its drift there "
        f"is {_fmt(r['dem']['separation_drift'])} h, against a total change of "
        f"{_fmt(r['dem']['separation_change'])} h)."
        if r["dem"]["steady"] else
        "**The DEM has not reached a steady state within its record**: the separation "
        f"still drifts by {_fmt(r['dem']['separation_drift'])} h over the steady window "
        f"(total change {_fmt(r['dem']['separation_change'])} h), so its 'steady' numbers "
        "(M, profiles) are those of the record's end and its segregation strain is "
        "measured against a provisional final state.")
    lines = [
        f"# DEM against continuum: {r['run']}",
        "",
        "## The cell",
        "",
        f"Equivalent depth h = {c['depth_m']:.4g} m ({c['depth_d_l']:.3g} d_l), bulk solids "
        f"fraction {c['solids_fraction']:.3f}, size ratio {c['size_ratio']:.3g}, mean "
        f"small-grain concentration {c['phi_mean']:.3f}, top pressure P0 = "
        f"{c['P0_Pa']:.4g} Pa, P0/W = {c['P0_over_W']:.3g}. The grains at the top move at "
        f"u0 = {c['top_velocity_m_s']:.4g} m/s; the plate at "
        f"{_fmt(c['plate_velocity_m_s'], '.4g')} m/s (slip {_fmt(c['slip'], '.1%')}). "
        f"The record covers a strain of {c['strain_of_record']:.4g} (t u0/h).",
        "",
        "## Closures measured from the particles (95 % intervals, batch means)",
        "",
        "| constant | DEM | paper |",
        "|---|---|---|",
        f"| mu1 (I0 = {m.I0} fixed) | {_interval(m.mu1)} | {PAPER_FRICTION['mu1']} |",
        f"| mu2 | {_interval(m.mu2)} | {PAPER_FRICTION['mu2']} |",
        f"| cA | {_interval(m.cA)} | {PAPER_CLOSURES['cA']} |",
        f"| cB | {_interval(m.cB)} | {PAPER_CLOSURES['cB']} |",
        (f"| cE | {m.cE.value:.5g} (fixed: not resolved, see below) | "
         f"{PAPER_CLOSURES['cE']} |" if m.cE_fixed
         else f"| cE | {_interval(m.cE)} | {PAPER_CLOSURES['cE']} |"),
        "",
        *([_joint_text(m), ""] if m.cE_fixed else []),
        f"Measured I spans {_fmt(m.I_range[0])} to {_fmt(m.I_range[1])}; the RMS difference "
        f"of the measured mu from the paper's mu(I) at the same I is "
        f"{_fmt(m.rms_paper_mu)} (from the fit: {_fmt(m.rms_fit_mu)}). The intervals do not "
        "include the choice of fit ranges or of the fixed I0; cB and cE are conditional "
        "on the measured cA.",
        "",
        f"![rheology]({figs['rheology']})",
        "",
        "## The continuum model against the DEM",
        "",
        "| | DEM | " + " | ".join(f"segen, {k}" for k in cont) + " |",
        "|---|---|" + "---|" * len(cont),
    ]
    sbs = r["dem"]["segen_budget_steady"]

    def row(label: str, dem_v: Any, key: str, spec: str = ".3g") -> str:
        return (f"| {label} | {_fmt(dem_v, spec)} | "
                + " | ".join(_fmt(v.get(key), spec) for v in cont.values()) + " |")

    lines += [
        row("steady M (DEM: second half of its record)", r["dem"]["M"], "M"),
        row("segregation strain (1 - 1/e of the separation)", r["dem"]["segregation_strain"],
            "segregation_strain"),
        row("segregation-time ratio DEM / segen", None,
            "segregation_time_ratio_dem_over_continuum"),
        row("RMS difference of steady u/u0", None, "rms_u"),
        row("RMS difference of steady phi_s", None, "rms_phi_steady"),
        row("RMS difference of phi_s(z, t) over the record", None, "rms_phi_space_time"),
        row("RMS difference of (z_l - z_s)/h over the record", None, "rms_separation"),
        row("RMS difference of E_gp over the record", None, "rms_E_gp"),
        row("E_gp at the start (DEM: its packed graded start)", r["dem"]["E_gp_start"],
            "E_gp_start"),
        row("strain at which segen is steady", None, "steady_strain", ".4g"),
        "",
        "The continuum's steady profiles are its steady state; the DEM's are the mean of "
        "the steady window of its record. " + steady_text,
        "",
        f"![steady profiles]({figs['steady_profiles']})",
        "",
        f"![phi(z, t)]({figs['phi_space_time']})",
        "",
        f"![separation]({figs['separation']})",
        "",
        "## Energetics",
        "",
        "`segen budget` on the DEM fields (small grains; closure terms with segen's "
        "closures, i.e. the paper's), means over the steady window, beside the continuum's "
        "steady values (energies / rho Phi g h^2, rates / rho Phi g h u0):",
        "",
        "| | DEM fields (segen budget) | " + " | ".join(f"segen, {k}" for k in cont) + " |",
        "|---|---|" + "---|" * len(cont),
        f"| E_gp | {_fmt(sbs.get('E_gp'))} | "
        + " | ".join(_fmt(v.get('E_gp_steady')) for v in cont.values()) + " |",
        f"| Psi_gps | {_fmt(sbs.get('Psi_gps'))} | "
        + " | ".join(_fmt(v.get('Psi_gps_steady')) for v in cont.values()) + " |",
        f"| Psi_gpd | {_fmt(sbs.get('Psi_gpd'))} | "
        + " | ".join(_fmt(v.get('Psi_gpd_steady')) for v in cont.values()) + " |",
        f"| measured conversion Psi_gp_measured | {_fmt(sbs.get('Psi_gp_measured'))} | "
        + " | ".join("(= Psi_gps - Psi_gpd)" for _ in cont.values()) + " |",
        f"| Psi_c (convection) | {_fmt(sbs.get('Psi_c'))} | "
        + " | ".join("0" for _ in cont.values()) + " |",
        "",
        "The GPE of the small grains changes by convection Psi_c and by the measured "
        "conversion Psi_gp_measured (the relative species flux); the walls are closed, so "
        "dE_gp/dt = Psi_c + Psi_gp_measured. Over the record:",
        "",
        f"- change of E_gp: {b['change']:.4g} J/m2; residual of the budget "
        f"{b['residual']:.3g} J/m2 ({_fmt(b['relative'], '.2%')} of the integrated |rate|), "
        f"standard error {b['standard_error']:.3g} J/m2 from the {b['n']} intervals: "
        f"the residual is {_fmt(b['t_value'], '.2f')} standard errors ({verdict}). "
        f"The standard error is {_fmt(strength)} times the change of E_gp: the "
        "instantaneous velocities of the snapshots (collisional fluctuations and the "
        "plate's vertical motion) dominate it, so "
        + ("the test is weak; denser dumps would sharpen it." if strength > 0.5 else
           "the test resolves the change."),
        f"- the sharper form, the small grains' GPE relative to phibar times the "
        f"mixture's (most of the layer's coherent vertical motion cancels): residual "
        f"{br['residual']:.3g} J/m2 ({_fmt(br['relative'], '.2%')}), standard error "
        f"{br['standard_error']:.3g} J/m2 ({_fmt(strength_rel)} times the change "
        f"{br['change']:.4g} J/m2): {_fmt(br['t_value'], '.2f')} standard errors "
        f"({verdict_rel})" + (
            f"; the same test on the grains themselves, without coarse-graining: "
            f"{_fmt(bp['t_value'], '.2f')} standard errors and "
            f"{_fmt(bp['relative'], '.2%')} (what is left there is the dump's own "
            "sampling of positions and velocities, not the kernel's)."
            if bp else ".")
        + "",
        f"- steady conversion (last half, / rho Phi g h u0): measured Psi_q "
        f"{_fmt(r['dem']['Psi_q_steady'])}; Psi_gps - Psi_gpd of the calibrated closures on "
        f"the same fields {_fmt(r['dem']['Psi_gps_minus_Psi_gpd_steady_calibrated'])}; of "
        f"the paper's: Psi_gps {_fmt(r['dem']['Psi_gps_steady_paper'])}, Psi_gpd "
        f"{_fmt(r['dem']['Psi_gpd_steady_paper'])}.",
        "",
        f"![energetics]({figs['energetics']})",
        "",
    ]
    if r["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in r["notes"]] + [""]
    return "\n".join(lines)
