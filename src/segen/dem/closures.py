"""The continuum model's closures measured from coarse-grained particle fields.

From the fields of :func:`segen.dem.coarse.coarse_grain` (profiles along z over time):

* **Rheology.** ``mu = T_xz / p`` against ``I = |gammadot| dbar / sqrt(p / rho)``
  (``docs/model.md``, constitutive laws), with ``gammadot = du/dz`` and
  ``dbar = phi d_s + (1 - phi) d_l``, fitted by Jop et al. (2006)'s
  ``mu(I) = mu1 + (mu2 - mu1) I / (I + I0)`` with ``I0`` fixed (the measured ``I``
  spans too narrow a range to fix three constants): linear least squares in
  ``(mu1, mu2)``. Beside it, the paper's constants for 143 um glass (Barker & Gray
  2017: mu1 0.342, mu2 0.557, I0 0.069).
* **Diffusivity.** ``D = sigma^2 / (2 lag)`` from the slope of the variance of the
  grains' z displacement against lag (:func:`segen.dem.coarse.mean_square_displacement`),
  per height bin, and ``cA = D / (|gammadot| dbar^2)`` (Utter & Behringer 2004).
* **Segregation.** The small-grain flux relative to the mixture is, in the model,
  ``q_s = -f phi (1 - phi) - D dphi/dz`` with
  ``f = cB rho g |gammadot| dbar^2 S(phi) / p``, ``S = (R - 1) + cE (1 - phi) (R - 1)^2``
  (Trewhela et al. 2021, paper eq. ``fsl``). With ``D`` from the measured ``cA``,
  ``-(q_s + D dphi/dz) = c1 X (R - 1) + c2 X (R - 1)^2 (1 - phi)``,
  ``X = rho g |gammadot| dbar^2 phi (1 - phi) / p``, is linear in ``c1 = cB`` and
  ``c2 = cB cE``; least squares over all nodes and times. The two regressors differ
  only by the factor ``(R - 1)(1 - phi)``, so over a DEM layer (phi between about 0.2
  and 0.8) they are correlated to 0.93-0.94 and the pair is poorly determined: in the
  steady I = 0.3 runs the joint fit gave cE = -0.6 and -6 with cB's interval spanning
  zero. :func:`measure_closures` therefore keeps the joint fit only when both
  intervals lie above zero (a negative ``cE`` is outside the closure's range), and
  otherwise fixes ``cE`` at the paper's value and fits ``cB`` alone (one
  well-conditioned regressor, ``X S(phi)``).

**Confidence intervals** (95 %) are batch means: the estimate is repeated on
``n_blocks`` consecutive blocks of time windows (or, for ``cA``, on the height bins),
and the interval is ``mean +- t_{0.975, n-1} s / sqrt(n)`` with ``s`` the standard
deviation of the block estimates. They include the grains' sampling noise and the
block-to-block drift, but not the choice of fit range or of the fixed ``I0``; ``cB``
and ``cE`` are conditional on the measured ``cA`` (its own interval is not propagated).
Nodes within ``wall_margin`` (default one large diameter) of either end of the layer
are left out: the grains layer against a wall and the coarse-graining kernel is
mirrored there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from segen.core.errors import InputError
from segen.laws.rheology import inertial_number
from segen.laws.segregation import (
    INERTIAL_RANGES,
    diffusivity_utter_behringer2004,
    mean_diameter,
    segregation_velocity_trewhela2021,
)

__all__ = [
    "PAPER_CLOSURES",
    "PAPER_FRICTION",
    "Estimate",
    "MeasuredClosures",
    "local_state",
    "SEGREGATION_LAW_RANGE",
    "inertial_number_profile",
    "closure_regressors",
    "fit_friction",
    "fit_diffusivity",
    "fit_segregation",
    "regressor_correlation",
    "measure_closures",
]

FloatArray = NDArray[np.float64]

#: The paper's closure constants (table ``tab:params``; cA: Utter & Behringer 2004;
#: cB, cE: Trewhela et al. 2021).
PAPER_CLOSURES = {"cA": 0.108, "cB": 0.3744, "cE": 2.0957}
#: Jop et al. (2006) constants for 143 um glass as used by Barker & Gray (2017).
PAPER_FRICTION = {"mu1": 0.342, "mu2": 0.557, "I0": 0.069}


@dataclass(frozen=True)
class Estimate:
    """A measured constant with its 95 % confidence interval.

    Attributes
    ----------
    value : float
        Mean of the block estimates.
    low, high : float
        The 95 % interval, ``value -+ t s / sqrt(n)``.
    n : int
        Number of blocks (or bins) behind the interval.
    paper : float or None
        The paper's value, for comparison.
    """

    value: float
    low: float
    high: float
    n: int
    paper: float | None = None

    @classmethod
    def from_blocks(cls, values: Sequence[float], paper: float | None = None) -> Estimate:
        """Batch-means estimate and interval from per-block values (non-finite dropped)."""
        from scipy.stats import t as student_t

        v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
        if v.size == 0:
            return cls(math.nan, math.nan, math.nan, 0, paper)
        if v.size == 1:
            return cls(float(v[0]), -math.inf, math.inf, 1, paper)
        half = float(student_t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
        return cls(float(v.mean()), float(v.mean() - half), float(v.mean() + half), int(v.size),
                   paper)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)

    @property
    def half_width(self) -> float:
        """Half the interval's width."""
        return 0.5 * (self.high - self.low)

    def text(self, spec: str = ".3g") -> str:
        """``value [low, high]``, and the paper's value if known."""
        s = f"{self.value:{spec}} [{self.low:{spec}}, {self.high:{spec}}]"
        return s if self.paper is None else s + f" (paper {self.paper:{spec}})"


@dataclass(frozen=True)
class MeasuredClosures:
    """The closures measured from one DEM run (see the module notes).

    ``points`` holds the (I, mu) pairs of the steady window for plotting, ``rms_paper``
    the RMS difference between the measured mu and the paper's mu(I) at the same I.
    """

    mu1: Estimate
    mu2: Estimate
    I0: float
    cA: Estimate
    cB: Estimate
    cE: Estimate
    I_range: tuple[float, float]
    rms_paper_mu: float
    rms_fit_mu: float
    #: True when the joint (cB, cE) fit was not resolved and cE is the paper's value
    cE_fixed: bool = False
    #: the joint two-constant fit (cB, cE and the correlation of their regressors)
    joint_fit: dict[str, Any] = field(default_factory=dict)
    points: dict[str, list[float]] = field(repr=False, default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready; points dropped)."""
        d = asdict(self)
        d.pop("points")
        return d


# --- local state ---------------------------------------------------------------------
def _attr(ds: xr.Dataset, name: str) -> float:
    try:
        return float(ds.attrs[name])
    except KeyError:
        raise InputError(f"fields lack the attribute {name!r} (not made by segen "
                         "coarse-grain?)") from None


def local_state(ds: xr.Dataset) -> dict[str, FloatArray]:
    """Shear rate, mean diameter, inertial number and friction at every node and time.

    Returns
    -------
    dict
        ``gammadot`` [s-1] (``du/dz``), ``dbar`` [m], ``I`` [1], ``mu`` [1]
        (``T_xz / p``, signed like ``gammadot``; NaN without stress fields),
        ``dphi_dz`` [m-1], on (time, z). ``dbar`` and ``I`` are segen's laws
        (:func:`segen.laws.segregation.mean_diameter`,
        :func:`segen.laws.rheology.inertial_number`); the derivatives are
        ``numpy.gradient`` (first-order one-sided at the two end nodes).
    """
    d_s, d_l, rho = _attr(ds, "d_s"), _attr(ds, "d_l"), _attr(ds, "grain_density")
    z = ds.z.values
    u = ds.u.values
    phi = ds.phi_s.values
    gd = np.gradient(u, z, axis=-1)
    dphi = np.gradient(phi, z, axis=-1)
    dbar = mean_diameter(phi, d_l, d_l / d_s)
    if "p" in ds and "T_xz" in ds:
        p = ds.p.values
        with np.errstate(invalid="ignore", divide="ignore"):  # p = 0 in an empty bin
            I = inertial_number(gd, dbar, p, rho)
            mu = ds.T_xz.values / p * np.sign(gd)
    else:
        I = mu = np.full_like(u, np.nan)
    return {"gammadot": gd, "dbar": dbar, "I": I, "mu": mu, "dphi_dz": dphi}


def _interior(ds: xr.Dataset, wall_margin: float | None) -> NDArray[np.bool_]:
    """Nodes at least ``wall_margin`` inside the layer, on (time, z).

    The layer's top at each time is its equivalent depth ``int Phi dz / Phi_b``
    (``Phi_b`` the median solids fraction of the packed nodes): the plate's height
    varies, and above it the grid is empty.
    """
    from scipy.integrate import trapezoid

    d_l = _attr(ds, "d_l")
    margin = 1.0 * d_l if wall_margin is None else wall_margin
    z = ds.z.values
    Phi = np.nan_to_num(ds.solids_fraction.values)
    bulk = float(np.median(Phi[Phi > 0.3 * Phi.max()]))
    top = z[0] + trapezoid(Phi, z, axis=-1) / bulk
    return np.asarray((z[None, :] >= z[0] + margin) & (z[None, :] <= top[:, None] - margin))


#: The range of the local inertial number in which the segregation law of Trewhela,
#: Ancey & Gray (2021) was found to hold in DEM (Zhao, Noto, Li, Trewhela & Ulloa,
#: arXiv 2507.01248, 2025) [1]: the law's entry of
#: :data:`segen.laws.segregation.INERTIAL_RANGES`.
SEGREGATION_LAW_RANGE = INERTIAL_RANGES[("velocity", "trewhela2021")][:2]


def inertial_number_profile(ds: xr.Dataset, *, start: float = 0.5,
                            wall_margin: float | None = None) -> dict[str, Any]:
    """The steady inertial-number profile ``I(z)`` of coarse-grained fields.

    ``I = |du/dz| dbar / sqrt(p / rho)`` (:func:`local_state`) of the time means of
    ``u``, ``phi_s`` and ``p`` over the steady window, the last ``1 - start`` of the
    record (the mean profile, not the mean of the noisy instantaneous gradients). The
    interior is the nodes at least ``wall_margin`` (default 1 d_l) inside the layer
    (:func:`_interior`, as the friction fit) at every time of the window.

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields with ``u``, ``phi_s``, the stress (``p``, ``T_xz``) and
        ``solids_fraction``.
    start : float
        Fraction of the run before the steady window [1].
    wall_margin : float, optional
        Nodes this close to the wall or the layer's top are left out [m].

    Returns
    -------
    dict
        ``z_over_d_l`` (heights above the first node over d_l [1]), ``I`` [1] and
        ``interior`` (bool) at every node; over the interior: ``min``, ``median``,
        ``max`` of I [1], ``lowest`` (I at the lowest interior node [1]) and
        ``share_in_law_range``, the fraction of the interior nodes with I inside
        :data:`SEGREGATION_LAW_RANGE` [1]; NaN where the interior is empty.

    Raises
    ------
    InputError
        Fields without the stress (``p`` and ``T_xz``).
    """
    if "p" not in ds or "T_xz" not in ds:
        raise InputError("the fields have no stress p, T_xz (the dump had no c_stress "
                         "columns)")
    idx = _steady_indices(ds, start)
    steady = ds.isel(time=idx)
    st = local_state(steady.mean("time", keep_attrs=True).expand_dims("time"))
    I = np.abs(st["I"][0])
    inside = _interior(steady, wall_margin).all(axis=0) & np.isfinite(I)
    z = ds.z.values
    out: dict[str, Any] = {"z_over_d_l": (z - z[0]) / _attr(ds, "d_l"), "I": I,
                           "interior": inside}
    Ii = I[inside]
    lo, hi = SEGREGATION_LAW_RANGE
    if Ii.size:
        out.update(min=float(Ii.min()), median=float(np.median(Ii)), max=float(Ii.max()),
                   lowest=float(Ii[0]),
                   share_in_law_range=float(np.mean((Ii >= lo) & (Ii <= hi))))
    else:
        out.update(min=math.nan, median=math.nan, max=math.nan, lowest=math.nan,
                   share_in_law_range=math.nan)
    return out


def _blocks(n: int, n_blocks: int) -> list[NDArray[np.intp]]:
    n_blocks = max(1, min(n_blocks, n))
    return [b for b in np.array_split(np.arange(n), n_blocks) if b.size]


def _steady_indices(ds: xr.Dataset, start: float) -> NDArray[np.intp]:
    t = ds.time.values
    if not 0 <= start < 1:
        raise InputError(f"steady start {start!r} must be a fraction of the run in [0, 1)")
    k0 = int(start * t.size)
    return np.arange(k0, t.size)


# --- rheology ------------------------------------------------------------------------
def fit_friction(
    ds: xr.Dataset, *, start: float = 0.5, n_blocks: int = 5, I0: float = PAPER_FRICTION["I0"],
    wall_margin: float | None = None,
) -> tuple[Estimate, Estimate, dict[str, FloatArray]]:
    """``mu1``, ``mu2`` of ``mu(I) = mu1 + (mu2 - mu1) I/(I + I0)`` from the steady fields.

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields with ``p`` and ``T_xz``.
    start : float
        Fraction of the run before the steady window [1].
    n_blocks : int
        Blocks of the steady window for the confidence interval.
    I0 : float
        Fixed inertial-number scale [1].
    wall_margin : float, optional
        Nodes this close to a wall are left out [m]; default 1 d_l.

    Returns
    -------
    (Estimate, Estimate, dict)
        ``mu1``, ``mu2`` and the block-averaged points ``I``, ``mu``, ``z``.
    """
    if "T_xz" not in ds:
        raise InputError("the fields have no stress (the dump had no c_stress columns)")
    idx = _steady_indices(ds, start)
    est1, est2 = [], []
    pts: dict[str, list[float]] = {"I": [], "mu": [], "z": []}
    for b in _blocks(idx.size, n_blocks):
        sub = ds.isel(time=idx[b]).mean("time", keep_attrs=True).expand_dims("time")
        st = local_state(sub)
        keep = _interior(sub, wall_margin)[0] & np.isfinite(st["I"][0]) & (st["I"][0] > 0)
        I, mu = st["I"][0][keep], st["mu"][0][keep]
        pts["I"] += list(I)
        pts["mu"] += list(mu)
        pts["z"] += list(sub.z.values[keep])
        if I.size < 2:
            continue
        x = I / (I + I0)
        A = np.stack([1 - x, x], axis=1)
        coef, *_ = np.linalg.lstsq(A, mu, rcond=None)
        est1.append(float(coef[0]))
        est2.append(float(coef[1]))
    return (Estimate.from_blocks(est1, PAPER_FRICTION["mu1"]),
            Estimate.from_blocks(est2, PAPER_FRICTION["mu2"]),
            {k: np.asarray(v) for k, v in pts.items()})


# --- diffusivity ---------------------------------------------------------------------
def fit_diffusivity(
    ds: xr.Dataset, *, strain_range: tuple[float, float] = (0.5, 5.0),
    wall_margin: float | None = None,
) -> tuple[Estimate, dict[str, FloatArray]]:
    """``cA = D / (|gammadot| dbar^2)`` from the z-displacement variance, per height bin.

    ``D`` is half the least-squares slope of ``msd_z`` against lag over the lags whose
    local strain ``|gammadot| lag`` lies in ``strain_range`` (past the ballistic start,
    before the walls bound the displacements); all lags if fewer than two qualify.
    ``gammadot`` and ``dbar`` are the steady-window means in the bin.

    Returns
    -------
    (Estimate, dict)
        ``cA`` over the bins, and per bin ``z``, ``D`` [m2 s-1], ``gammadot``, ``dbar``.
    """
    if "msd_z" not in ds:
        raise InputError("the fields have no msd_z (coarse-grain with displacement "
                         "statistics: the default for profiles)")
    start_t = float(ds.attrs.get("msd_from_time", ds.time.values[0]))
    steady = ds.sel(time=ds.time >= start_t)
    if steady.sizes["time"] == 0:
        steady = ds
    st = local_state(steady.mean("time", keep_attrs=True).expand_dims("time"))
    z = steady.z.values
    inside = _interior(steady.mean("time", keep_attrs=True).expand_dims("time"),
                       wall_margin)[0]
    lag = ds.lag.values
    out: dict[str, list[float]] = {"z": [], "D": [], "gammadot": [], "dbar": [], "cA": []}
    for j, zb in enumerate(ds.z_msd.values):
        k = int(np.argmin(np.abs(z - zb)))
        if not inside[k]:
            continue
        gd, db = abs(float(st["gammadot"][0][k])), float(st["dbar"][0][k])
        msd = ds.msd_z.values[:, j]
        ok = np.isfinite(msd)
        strain = gd * lag
        sel = ok & (strain >= strain_range[0]) & (strain <= strain_range[1])
        if sel.sum() < 2:
            sel = ok
        if sel.sum() < 2 or gd <= 0:
            continue
        slope = np.polyfit(lag[sel], msd[sel], 1)[0]
        D = 0.5 * slope
        out["z"].append(float(zb))
        out["D"].append(D)
        out["gammadot"].append(gd)
        out["dbar"].append(db)
        out["cA"].append(D / (gd * db**2))
    return (Estimate.from_blocks(out["cA"], PAPER_CLOSURES["cA"]),
            {k: np.asarray(v) for k, v in out.items()})


# --- segregation ---------------------------------------------------------------------
def closure_regressors(ds: xr.Dataset, st: dict[str, FloatArray] | None = None
                       ) -> tuple[FloatArray, FloatArray]:
    """The regressors of the segregation flux, ``X (R - 1)`` and ``X (R - 1)^2 (1 - phi)``.

    ``X = rho g |gammadot| dbar^2 phi (1 - phi) / p`` [m s-1]: the flux
    ``f phi (1 - phi)`` of Trewhela et al. (2021)'s law (paper eq. ``fsl``,
    :func:`segen.laws.segregation.segregation_velocity_trewhela2021`) is
    ``cB X S(phi) = cB X (R - 1) + cB cE X (R - 1)^2 (1 - phi)``, linear in ``cB`` and
    ``cB cE``. The first regressor is that law's flux with ``cB = 1``, ``cE = 0``;
    non-finite where ``p = 0``.

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields with ``p``.
    st : dict, optional
        :func:`local_state` of ``ds`` (computed when not given).
    """
    rho, g = _attr(ds, "grain_density"), _attr(ds, "gravity")
    R = _attr(ds, "size_ratio")
    st = local_state(ds) if st is None else st
    phi = ds.phi_s.values
    with np.errstate(invalid="ignore", divide="ignore"):
        x1 = segregation_velocity_trewhela2021(
            st["gammadot"], st["dbar"], ds.p.values, phi, size_ratio=R, cB=1.0, cE=0.0,
            grain_density=rho, gravity=g) * (phi * (1 - phi))
    return x1, x1 * (R - 1) * (1 - phi)


def fit_segregation(
    ds: xr.Dataset, cA: float, *, start: float = 0.0, n_blocks: int = 5,
    wall_margin: float | None = None, min_mixing: float = 0.05, cE: float | None = None,
) -> tuple[Estimate, Estimate]:
    """``cB`` and ``cE`` from the species flux (see the module notes).

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields with ``p`` (the closure's pressure).
    cA : float
        Diffusivity constant used for the diffusive part of the flux [1].
    start : float
        Fraction of the run skipped (the momentum transient is short; the default uses
        the segregating transient too, where the flux is largest) [1].
    n_blocks : int
        Consecutive blocks of windows for the confidence interval.
    min_mixing : float
        Points with ``phi (1 - phi)`` below this are left out [1].
    cE : float, optional
        Fix ``cE`` at this value and fit ``cB`` alone (regressor ``X S(phi)``) [1];
        by default both are fitted.

    Returns
    -------
    (Estimate, Estimate)
        ``cB`` and ``cE`` (``cE = c2 / c1`` per block; with ``cE`` given, an estimate
        with ``n = 0`` and a zero-width interval at that value).
    """
    if "p" not in ds:
        raise InputError("the fields have no pressure (the dump had no c_stress columns)")
    idx = _steady_indices(ds, start)
    st = local_state(ds)
    inside = _interior(ds, wall_margin)
    phi = ds.phi_s.values
    p = ds.p.values
    q = ds.q_s_z.values
    X1, X2 = closure_regressors(ds, st)
    # the modelled flux is -f phi (1 - phi) - D dphi/dz: what D leaves is the segregation
    Y = -(q + diffusivity_utter_behringer2004(st["gammadot"], st["dbar"], cA=cA)
          * st["dphi_dz"])
    good = inside & (phi * (1 - phi) >= min_mixing) & np.isfinite(X1) & np.isfinite(Y) & (p > 0)
    cBs, cEs = [], []
    for b in _blocks(idx.size, n_blocks):
        rows = idx[b]
        m = good[rows]
        x1 = X1[rows][m]
        x2 = X2[rows][m]
        y = Y[rows][m]
        if y.size < 3:
            continue
        if cE is not None:
            # one regressor, X S(phi) with the given cE: cB = <x y> / <x x>
            xs = x1 + cE * x2
            cBs.append(float(xs @ y / (xs @ xs)))
            continue
        coef, *_ = np.linalg.lstsq(np.stack([x1, x2], axis=1), y, rcond=None)
        cBs.append(float(coef[0]))
        cEs.append(float(coef[1] / coef[0]) if coef[0] != 0 else math.nan)
    est_cB = Estimate.from_blocks(cBs, PAPER_CLOSURES["cB"])
    if cE is not None:
        return est_cB, Estimate(float(cE), float(cE), float(cE), 0, PAPER_CLOSURES["cE"])
    return est_cB, Estimate.from_blocks(cEs, PAPER_CLOSURES["cE"])


def regressor_correlation(ds: xr.Dataset, *, wall_margin: float | None = None,
                          min_mixing: float = 0.05) -> float:
    """Correlation of the two regressors of the joint ``cB``, ``cE`` fit [1].

    ``X (R - 1)`` and ``X (R - 1)^2 (1 - phi)`` over the nodes :func:`fit_segregation`
    uses; near 1 means the data cannot tell ``cB`` from ``cB cE``.
    """
    phi = ds.phi_s.values
    p = ds.p.values
    X1, X2 = closure_regressors(ds)
    good = (_interior(ds, wall_margin) & (phi * (1 - phi) >= min_mixing)
            & np.isfinite(X1) & (p > 0))
    x1, x2 = X1[good], X2[good]
    if x1.size < 3:
        return math.nan
    return float(np.corrcoef(x1, x2)[0, 1])


def measure_closures(
    ds: xr.Dataset, *, start: float = 0.5, n_blocks: int = 5,
    wall_margin: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> MeasuredClosures:
    """All closures of one run: mu(I), cA, cB, cE with 95 % intervals.

    Parameters
    ----------
    ds : xarray.Dataset
        Coarse-grained fields (profiles along z over time, with stress and ``msd_z``).
    start : float
        Fraction of the run before the steady window of the rheology [1].
    n_blocks : int
        Blocks for the batch-means intervals.
    wall_margin : float, optional
        Nodes this close to a wall are left out [m]; default 1 d_l.
    progress : callable, optional
        Called with the name of each step.
    """
    from segen.laws.parameters import Rheology
    from segen.laws.rheology import friction, friction_jop2006

    mu1, mu2, pts = fit_friction(ds, start=start, n_blocks=n_blocks, wall_margin=wall_margin)
    if progress:
        progress("friction")
    cA, _ = fit_diffusivity(ds, wall_margin=wall_margin)
    if progress:
        progress("diffusivity")
    cB, cE = fit_segregation(ds, cA.value, n_blocks=n_blocks, wall_margin=wall_margin)
    joint: dict[str, Any] = {"cB": cB.as_dict(), "cE": cE.as_dict(),
                             "regressor_correlation": regressor_correlation(
                                 ds, wall_margin=wall_margin)}
    resolved = cB.low > 0 and cE.low > 0
    if not resolved:
        # the pair is not determined by the data, or cE < 0, which the closure does not
        # admit (module notes): cE at the paper's value, cB fitted alone
        cB, cE = fit_segregation(ds, cA.value, n_blocks=n_blocks, wall_margin=wall_margin,
                                 cE=PAPER_CLOSURES["cE"])
    I0 = PAPER_FRICTION["I0"]
    I, mu = pts["I"], pts["mu"]
    paper_mu = friction(I, Rheology()) if I.size else np.empty(0)
    fit_mu = friction_jop2006(I, mu1.value, mu2.value, I0) if I.size else np.empty(0)

    def rms(a: FloatArray) -> float:
        return float(np.sqrt(np.mean(a**2))) if a.size else math.nan

    return MeasuredClosures(
        mu1=mu1, mu2=mu2, I0=I0, cA=cA, cB=cB, cE=cE, cE_fixed=not resolved,
        joint_fit=joint,
        I_range=(float(I.min()) if I.size else math.nan, float(I.max()) if I.size else math.nan),
        rms_paper_mu=rms(mu - paper_mu), rms_fit_mu=rms(mu - fit_mu),
        points={"I": list(map(float, I)), "mu": list(map(float, mu)),
                "z": list(map(float, pts["z"]))},
    )
