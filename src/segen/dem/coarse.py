"""Coarse-graining of particle snapshots into continuum fields.

A field at a grid node ``x`` is a kernel-weighted sum over the grains (Goldhirsch 2010,
"Stress, stress asymmetry and couple stress: from discrete particles to continuous
fields", Granular Matter 12, 239; Weinhart et al. 2012, Granular Matter 14, 289)::

    Phi(x)     = sum_i V_i K_i(x) / A            solids volume fraction
    Phi_s(x)   = sum_{i small} V_i K_i(x) / A    small-grain volume fraction, phi_s = Phi_s/Phi
    u(x)       = sum_i m_i v_i K_i(x) / sum_i m_i K_i(x)      mixture (mass-averaged) velocity
    q_s(x)     = [sum_{i small} V_i v_i K_i(x) / A - Phi_s u] / Phi  = phi_s (u_s - u)
    T^c(x)     = sum_i sigma_i V_i K_i(x) / A    contact stress (the per-atom virial)
    T^k(x)     = -sum_i m_i v'_i v'_i K_i(x) / A,  v'_i = v_i - u(x_i)   kinetic stress
    T = T^c + T^k,  p = -tr(T)/3                 (tension positive)

``A`` is the product of the lengths of the periodic axes averaged over (``Lx Ly`` for a
profile along z). The kernel is a product of 1-D kernels, one per resolved axis:

* ``"gaussian"``: ``exp(-s^2 / (2 w^2)) / (sqrt(2 pi) w)``, ``w`` the width
  (standard deviation), cut at ``|s| = c w`` (``c = 4`` by default; see
  :func:`gaussian_cut_error` for what the cut changes);
* ``"lucy"``: ``(5/(4c)) (1 + 3|s|/c) (1 - |s|/c)^3`` for ``|s| < c`` (Lucy 1977), with
  cut-off ``c = w / 0.3086`` so that ``w`` is again its standard deviation.

The default width is half a large diameter, so that the kernel's +-1 standard deviation
spans one large diameter. **Exact mass conservation**: each grain's kernel is
normalised on the grid itself, ``sum_j K_i(x_j) W_j = 1`` with ``W_j`` the quadrature
weights of the grid (trapezoidal along z, uniform on periodic axes), so the quadrature
of a coarse-grained density returns the grains' total exactly (to round-off), also for
grains whose kernel is cut by a wall. At the walls (the ends of the z grid) each grain
is mirrored, ``K(z - z_i) + K(z - (2 z_lo - z_i)) + K(z - (2 z_hi - z_i))``, so a
uniform field stays uniform up to the walls; a field's slope is still smoothed there
(within about two widths of a wall a linear profile bends towards zero slope).

The contact stress is assigned to grain centres (each grain carries its own share
``sigma_i V_i``, as LAMMPS's ``compute stress/atom`` splits every contact half and
half), not spread along the branch vector; the difference is of order
``d^2 d^2 T/dz^2`` and is within the kernel's own smoothing. Contacts with grains that
are not in the dump (the frozen wall, the plate) lose the wall's half, which lowers
the contact stress within about one diameter of a wall.

Each grain's kernel is evaluated only on the nodes it reaches, one snapshot at a time
(:func:`coarse_grain_dumps` reads them from the dump files one by one), so memory is
bounded by one snapshot and the grid.

Units: LAMMPS ``units lj`` runs are converted to SI with the run's scales (see
:class:`Units`); fields are written in the schema read by ``segen budget``.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from segen.core.errors import InputError
from segen.core.jit import jit
from segen.core.processes import fork_is_safe
from segen.dem.dump import STRESS_COLUMNS, Snapshot, SnapshotLocation, index_dump, read_snapshot

__all__ = [
    "Units",
    "KERNELS",
    "kernel_matrix",
    "small_species",
    "coarse_grain",
    "coarse_grain_dumps",
    "gaussian_cut_error",
    "GAUSSIAN_CUTOFF",
    "mean_square_displacement",
    "missing_run_json",
    "read_run_info",
    "LUCY_STD",
]

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: Standard deviation of the Lucy kernel in units of its cut-off c.
LUCY_STD = math.sqrt(2.0 / 21.0)  # = 0.30861...
#: Where the Gaussian kernel is cut by default [widths] (:func:`gaussian_cut_error`).
GAUSSIAN_CUTOFF = 4.0
#: Stress component names in LAMMPS's order (compute stress/atom).
STRESS_ORDER = ("xx", "yy", "zz", "xy", "xz", "yz")
_AXIS = {"x": 0, "y": 1, "z": 2}


# --- units ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Units:
    """Scales converting the run's units to SI.

    Attributes
    ----------
    length : float
        Metres per length unit [m] (the large diameter in metres for ``units lj``
        with ``d_l = 1``).
    mass : float
        Kilograms per mass unit [kg].
    time : float
        Seconds per time unit [s].
    description : str
        How the scales were obtained (written into the fields' attributes).
    """

    length: float = 1.0
    mass: float = 1.0
    time: float = 1.0
    description: str = "the dump's units are taken as SI"

    @property
    def velocity(self) -> float:
        """[m s-1] per velocity unit."""
        return self.length / self.time

    @property
    def stress(self) -> float:
        """[Pa] per stress unit (mass / (length time^2))."""
        return self.mass / (self.length * self.time**2)

    @property
    def density(self) -> float:
        """[kg m-3] per density unit."""
        return self.mass / self.length**3

    @property
    def acceleration(self) -> float:
        """[m s-2] per acceleration unit."""
        return self.length / self.time**2

    @classmethod
    def from_run(cls, run: Mapping[str, Any]) -> Units:
        """The LJ-to-SI scales of a DEM run from its ``run.json``.

        In ``units lj`` a run fixes its grain density ``rho_lj`` and gravity ``g_lj``;
        with the SI values ``si_length_m`` (the large diameter in m),
        ``si_density_kg_m3`` and ``si_gravity_m_s2`` the scales are

            L = si_length_m,   M = si_density_kg_m3 L^3 / rho_lj,
            tau = sqrt(g_lj L / si_gravity_m_s2)

        so that density and gravity are the SI ones. Velocities scale with
        ``L / tau``, stresses with ``M / (L tau^2)``.
        """
        try:
            L = float(run["si_length_m"])
            rho_si = float(run["si_density_kg_m3"])
            g_si = float(run["si_gravity_m_s2"])
            rho_lj = float(run["grain_density"])
            g_lj = float(run["gravity"])
        except KeyError as e:
            raise InputError(f"run.json lacks {e.args[0]!r} (needed for the SI scales)"
                             ) from None
        except (TypeError, ValueError) as e:
            raise InputError(f"run.json: a scale is not a number ({e})") from None
        if not all(v > 0 and math.isfinite(v) for v in (L, rho_si, g_si, rho_lj, g_lj)):
            raise InputError("run.json: si_length_m, si_density_kg_m3, si_gravity_m_s2, "
                             "grain_density and gravity must be positive")
        M = rho_si * L**3 / rho_lj
        tau = math.sqrt(g_lj * L / g_si)
        text = (f"LAMMPS units lj converted to SI: length L = si_length_m = {L:.6g} m; "
                f"mass M = si_density_kg_m3 L^3 / grain_density = {M:.6g} kg; time "
                f"tau = sqrt(gravity L / si_gravity_m_s2) = {tau:.6g} s; velocity L/tau, "
                f"stress M/(L tau^2) = {M / (L * tau**2):.6g} Pa")
        return cls(L, M, tau, text)


def read_run_info(path: str | Path) -> dict[str, Any]:
    """The DEM run's ``run.json`` as a dict (a one-line error if absent or malformed).

    A missing ``run.json`` beside a ``dumps/`` folder with dumps in it is a run that
    has not finished (the DEM engine writes ``run.json`` last): the error says so.
    """
    try:
        with open(path) as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(_incomplete_run(Path(path).parent)
                         or f"run description {str(path)!r} not found") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def _incomplete_run(folder: Path) -> str | None:
    """The error for a DEM run folder with dumps but no ``run.json``, else None."""
    dumps = sorted((folder / "dumps").glob("*.dump")) if (folder / "dumps").is_dir() else []
    if not dumps or (folder / "run.json").exists():
        return None
    try:
        n = len(index_dump(dumps))
    except InputError:  # a file cut inside its first header: count what is there
        n = 0
        for f in dumps:
            with open(f, "rb") as fh:
                n += fh.read().count(b"ITEM: TIMESTEP")
    where = folder if str(folder) not in ("", ".") else Path.cwd()
    return (f"{where}: this run is incomplete ({n} snapshot{'' if n == 1 else 's'}): "
            "dumps/ holds snapshots but there is no run.json, which the DEM run writes "
            "when it finishes; wait for it, or give --run-json")


def missing_run_json(dumps: Sequence[str | Path]) -> str:
    """The error for dumps found without a ``run.json`` next to them or one folder up."""
    first = Path(dumps[0])
    for folder in (first.parent, first.parent.parent):
        text = _incomplete_run(folder)
        if text:
            return text
    return ("no run.json found: give --run-json, or --grain-density and --gravity for a "
            "dump in SI units")


# --- kernels -------------------------------------------------------------------------
def _gaussian(s: FloatArray, w: float) -> FloatArray:
    return np.asarray(np.exp(-0.5 * (s / w) ** 2) / (math.sqrt(2.0 * math.pi) * w))


def _lucy(s: FloatArray, w: float) -> FloatArray:
    c = w / LUCY_STD
    x = np.minimum(np.abs(s) / c, 1.0)
    return np.asarray(5.0 / (4.0 * c) * (1.0 + 3.0 * x) * (1.0 - x) ** 3)


#: 1-D kernels by name: ``K(s, w)`` with unit integral and standard deviation ``w``.
KERNELS = {"gaussian": _gaussian, "lucy": _lucy}


def _quadrature_weights(nodes: FloatArray, periodic: bool) -> FloatArray:
    if periodic:
        return np.full(nodes.size, (nodes[1] - nodes[0]) if nodes.size > 1 else 1.0)
    w = np.zeros(nodes.size)
    dz = np.diff(nodes)
    w[:-1] += dz / 2
    w[1:] += dz / 2
    return w


def kernel_matrix(
    centres: FloatArray,
    nodes: FloatArray,
    width: float,
    kind: str = "gaussian",
    period: float | None = None,
    cutoff: float | None = None,
) -> FloatArray:
    """Normalised kernel values ``K_i(x_j)`` of grains at ``centres`` on ``nodes`` [1/length].

    Parameters
    ----------
    centres : ndarray, shape (n,)
        Grain positions along one axis [length].
    nodes : ndarray, shape (m,)
        Grid nodes, increasing (uniform if ``period`` is given) [length].
    width : float
        Kernel standard deviation ``w`` [length].
    kind : {"gaussian", "lucy"}
        The kernel (see the module notes).
    period : float, optional
        Length of a periodic axis; the kernel then sums the grain's images.
    cutoff : float, optional
        Cut the Gaussian (each image of it) where ``|s| >= cutoff width``; default not
        cut. This dense matrix is the reference of the coarse-graining, which only
        visits the nodes a grain reaches.

    Returns
    -------
    ndarray, shape (n, m)
        Rows normalised so that ``K @ W = 1`` with ``W`` the grid's quadrature weights
        (trapezoidal, or uniform on a periodic axis): the exact-conservation property.
        On a bounded axis the kernel includes the grain's mirror images in the two end
        nodes (the walls).
    """
    try:
        K0 = KERNELS[kind]
    except KeyError:
        raise InputError(f"kernel {kind!r} is not one of {', '.join(KERNELS)}") from None
    if cutoff is None or kind != "gaussian":
        K1 = K0
    else:
        reach = float(cutoff) * width

        def K1(s: FloatArray, w: float) -> FloatArray:
            return np.where(np.abs(s) < reach, K0(s, w), 0.0)
    if not (width > 0 and math.isfinite(width)):
        raise InputError(f"kernel width {width!r} must be positive")
    s = nodes[None, :] - centres[:, None]
    if period is None:
        # Mirror images in both walls: a uniform field stays uniform up to the walls
        # and each grain's kernel integrates to one over the domain.
        lo, hi = nodes[0], nodes[-1]
        z = centres[:, None]
        K = K1(s, width) + K1(nodes[None, :] - (2 * lo - z), width) + K1(
            nodes[None, :] - (2 * hi - z), width)
    else:
        s = (s + 0.5 * period) % period - 0.5 * period
        K = K1(s, width)
        for k in (1, 2):  # images, for kernels wider than a sixth of the period
            if k * period < 8 * width:
                K = K + K1(s - k * period, width) + K1(s + k * period, width)
    W = _quadrature_weights(nodes, period is not None)
    norm = K @ W
    if np.any(norm <= 0):
        raise InputError("a grain lies farther than the kernel's reach from every grid node; "
                         "widen the kernel or refine the grid")
    return np.asarray(K / norm[:, None])


# --- species -------------------------------------------------------------------------
def small_species(
    snapshot: Snapshot, small_types: Sequence[int] | None = None
) -> NDArray[np.bool_]:
    """Which grains are small: by type if given, else the smaller diameter cluster.

    Without ``small_types`` the diameters are split at the largest gap between their
    sorted logarithms (the two clusters of a bidisperse or moderately polydisperse
    mixture); the cluster of smaller diameters is the small species.
    """
    if small_types is not None:
        t = snapshot["type"].astype(int)
        small = np.isin(t, np.asarray(list(small_types), dtype=int))
        if not small.any():
            raise InputError(f"no grain has a type in --small-types {list(small_types)}")
        return small
    d = _diameters(snapshot)
    logs = np.unique(np.round(np.log(d), 9))
    if logs.size < 2:
        raise InputError("all grains have the same diameter: cannot tell the species apart "
                         "(give --small-types)")
    gaps = np.diff(logs)
    k = int(np.argmax(gaps))
    cut = 0.5 * (logs[k] + logs[k + 1])
    return np.asarray(np.log(d) < cut)


def _diameters(s: Snapshot) -> FloatArray:
    if s.has("diameter"):
        return s["diameter"]
    if s.has("radius"):
        return 2.0 * s["radius"]
    raise InputError("the dump has neither a 'diameter' nor a 'radius' column")


def _velocity(s: Snapshot) -> FloatArray:
    return np.stack([s["vx"], s["vy"], s["vz"]], axis=1)


def _positions(s: Snapshot) -> FloatArray:
    cols = []
    for a in "xyz":
        cols.append(s[a] if s.has(a) else s[a + "u"])
    return np.stack(cols, axis=1)


# --- the sparse kernel ---------------------------------------------------------------
@jit
def _k1(kind: int, s: float, w: float, c: float) -> float:
    """One 1-D kernel value (kind 0 Gaussian of width w, 1 Lucy of cut-off c)."""
    if kind == 0:
        return math.exp(-0.5 * (s / w) ** 2) / (math.sqrt(2.0 * math.pi) * w)
    x = min(abs(s) / c, 1.0)
    return 5.0 / (4.0 * c) * (1.0 + 3.0 * x) * (1.0 - x) ** 3


@jit
def _kc(kind: int, s: float, w: float, c: float, reach: float) -> float:
    """The kernel cut at ``reach`` (zero for ``|s| >= reach``)."""
    if abs(s) < reach:
        return _k1(kind, s, w, c)
    return 0.0


@jit
def _band(x: float, nodes: FloatArray, weights: FloatArray, period: float, kind: int,
          w: float, c: float, reach: float, idx: NDArray[np.int64], val: FloatArray) -> int:
    """The nodes a grain at ``x`` reaches along one axis and its normalised kernel there.

    Fills ``idx[:m]``, ``val[:m]`` and returns ``m``, or -1 if no node is reached. The
    values are those of :func:`kernel_matrix` (mirror images on a bounded axis, periodic
    images on a periodic one), cut at ``reach``, over the nodes where they can be
    nonzero, normalised so that ``sum val W = 1``.
    """
    n = nodes.size
    h = nodes[1] - nodes[0]
    m = 0
    if period == 0.0:
        lo, hi = nodes[0], nodes[n - 1]
        zl, zh = 2.0 * lo - x, 2.0 * hi - x
        j0, j1 = 0, n - 1
        if reach < math.inf:
            j0, j1 = n, -1
            for img in (x, zl, zh):
                a = max(int(math.floor((img - reach - lo) / h)) - 1, 0)
                b = min(int(math.ceil((img + reach - lo) / h)) + 1, n - 1)
                if a <= b:
                    j0 = min(j0, a)
                    j1 = max(j1, b)
        for j in range(j0, j1 + 1):
            v = _kc(kind, nodes[j] - x, w, c, reach) + _kc(kind, nodes[j] - zl, w, c, reach) \
                + _kc(kind, nodes[j] - zh, w, c, reach)
            idx[m] = j
            val[m] = v
            m += 1
    else:
        P = period
        if reach == math.inf or 2.0 * reach / h + 3.0 >= n:
            for j in range(n):
                s = nodes[j] - x
                s = (s + 0.5 * P) % P - 0.5 * P
                v = _kc(kind, s, w, c, reach)
                for k in (1, 2):  # images, for kernels wider than a sixth of the period
                    if k * P < 8.0 * w:
                        v = v + _kc(kind, s - k * P, w, c, reach) \
                            + _kc(kind, s + k * P, w, c, reach)
                idx[m] = j
                val[m] = v
                m += 1
        else:  # the kernel is shorter than the period: each node once, nearest image
            j0 = int(math.floor((x - reach - nodes[0]) / h)) - 1
            j1 = int(math.ceil((x + reach - nodes[0]) / h)) + 1
            for jj in range(j0, j1 + 1):
                j = jj % n
                s = nodes[j] - x
                s = (s + 0.5 * P) % P - 0.5 * P
                idx[m] = j
                val[m] = _kc(kind, s, w, c, reach)
                m += 1
    norm = 0.0
    for t in range(m):
        norm += val[t] * weights[idx[t]]
    if not norm > 0.0:
        return -1
    for t in range(m):
        val[t] = val[t] / norm
    return m


@jit
def _spread(pos: FloatArray, vals: FloatArray, out: FloatArray, nodes: FloatArray,
            weights: FloatArray, sizes: NDArray[np.int64], periods: FloatArray, kind: int,
            w: float, c: float, reach: float) -> int:
    """Add ``vals[i, q] K_i(x_j)`` of every grain to ``out[j0, j1, j2, q]``.

    ``pos[:, a]`` are the grains' coordinates along the resolved axes ``a`` (one to
    three; ``nodes[a, :sizes[a]]``, ``weights``, ``periods`` likewise, period 0 for the
    bounded axis); ``out`` has one node along the axes that are not resolved. Returns
    -1, or the first grain whose kernel reaches no node.
    """
    nax = pos.shape[1]
    nmax = nodes.shape[1]
    idx = np.zeros((3, nmax), np.int64)
    val = np.ones((3, nmax))
    cnt = np.ones(3, np.int64)
    nq = vals.shape[1]
    for i in range(pos.shape[0]):
        for a in range(nax):
            na = sizes[a]
            m = _band(pos[i, a], nodes[a, :na], weights[a, :na], periods[a], kind, w, c,
                      reach, idx[a], val[a])
            if m < 0:
                return i
            cnt[a] = m
        for t0 in range(cnt[0]):
            j0 = idx[0, t0]
            v0 = val[0, t0]
            for t1 in range(cnt[1]):
                j1 = idx[1, t1]
                v01 = v0 * val[1, t1]
                for t2 in range(cnt[2]):
                    j2 = idx[2, t2]
                    k = v01 * val[2, t2]
                    for q in range(nq):
                        out[j0, j1, j2, q] += vals[i, q] * k
    return -1


# --- the grid ------------------------------------------------------------------------
@dataclass(frozen=True)
class _Axis:
    name: str
    nodes: FloatArray
    period: float | None


def _parse_grid(grid: Sequence[int] | None, n_z: int) -> dict[str, int]:
    """Resolved axes and their node counts; ``None`` = profile along z."""
    if grid is None:
        return {"z": n_z}
    g = [int(v) for v in grid]
    if len(g) == 2:
        return {"x": g[0], "z": g[1]}
    if len(g) == 3:
        return {"x": g[0], "y": g[1], "z": g[2]}
    raise InputError(f"--grid takes 2 (nx, nz) or 3 (nx, ny, nz) counts, got {len(g)}")


#: Grains spread at a time (bounds the per-grain work arrays).
_CHUNK = 1 << 16


@dataclass(frozen=True)
class _Kernel:
    """The grid and kernel in the form :func:`_spread` takes."""

    axes: tuple[_Axis, ...]
    kind: int
    width: float
    lucy_c: float
    reach: float
    nodes: FloatArray
    weights: FloatArray
    sizes: NDArray[np.int64]
    periods: FloatArray

    @classmethod
    def build(cls, axes: Sequence[_Axis], kernel: str, width: float,
              cutoff: float | None) -> _Kernel:
        if kernel not in KERNELS:
            raise InputError(f"kernel {kernel!r} is not one of {', '.join(KERNELS)}")
        if not (width > 0 and math.isfinite(width)):
            raise InputError(f"kernel width {width!r} must be positive")
        nmax = max(a.nodes.size for a in axes)
        nodes = np.zeros((len(axes), nmax))
        weights = np.zeros((len(axes), nmax))
        for k, a in enumerate(axes):
            nodes[k, :a.nodes.size] = a.nodes
            weights[k, :a.nodes.size] = _quadrature_weights(a.nodes, a.period is not None)
        lucy_c = width / LUCY_STD
        if kernel == "lucy":
            reach = lucy_c
        else:
            reach = math.inf if cutoff is None else float(cutoff) * width  # inf: not cut
        return cls(tuple(axes), 0 if kernel == "gaussian" else 1, float(width), lucy_c,
                   reach, nodes, weights, np.array([a.nodes.size for a in axes], np.int64),
                   np.array([a.period or 0.0 for a in axes]))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.nodes.size for a in self.axes)

    def zeros(self, nq: int) -> FloatArray:
        shape = self.shape + (1,) * (3 - len(self.axes)) + (nq,)
        return np.zeros(shape)

    def spread(self, pos: FloatArray, vals: FloatArray, out: FloatArray,
               step: int, ids: FloatArray | None) -> None:
        """Add the kernel sums of ``vals`` (grains x quantities) to ``out``."""
        cols = np.ascontiguousarray(pos[:, [_AXIS[a.name] for a in self.axes]])
        bad = _spread(cols, np.ascontiguousarray(vals), out, self.nodes, self.weights,
                      self.sizes, self.periods, self.kind, self.width, self.lucy_c,
                      self.reach)
        if bad >= 0:
            who = f"atom {int(ids[bad])}" if ids is not None else f"row {bad + 1}"
            raise InputError(f"timestep {step}: {who} lies farther than the kernel's reach "
                             "from every grid node; widen the kernel or refine the grid")

    def fields(self, out: FloatArray) -> list[FloatArray]:
        """The quantities of an accumulator, each on the grid's shape."""
        return [np.ascontiguousarray(out[..., q]).reshape(self.shape)
                for q in range(out.shape[-1])]


# --- checks on the grains ------------------------------------------------------------
def _atom(s: Snapshot, k: int) -> str:
    return f"atom id {int(s['id'][k])}" if s.has("id") else f"row {k + 1}"


def _refuse(s: Snapshot, bad: NDArray[np.bool_], label: str, values: FloatArray,
            rule: str) -> None:
    if bad.any():
        k = int(np.argmax(bad))
        more = int(bad.sum()) - 1
        others = f" (and {more} other grain{'s' if more > 1 else ''})" if more else ""
        raise InputError(f"timestep {s.timestep}: {_atom(s, k)} has {label} "
                         f"{float(values[k])!r}{others}; {rule}")


def _check_grains(s: Snapshot) -> None:
    """Refuse duplicate ids, non-positive sizes or masses, non-finite positions or velocities.

    Only the columns the snapshot holds are checked (the extent scan reads a few).
    """
    if s.has("id"):
        ids = s["id"]
        srt = np.sort(ids) if not np.all(ids[1:] >= ids[:-1]) else ids
        dup = np.nonzero(srt[1:] == srt[:-1])[0]
        if dup.size:
            raise InputError(f"timestep {s.timestep}: atom id {int(srt[dup[0]])} appears "
                             f"more than once ({dup.size} repeated id{'s' if dup.size > 1 else ''}"
                             "); a snapshot must list every grain once")
    for name in ("diameter", "radius", "mass"):
        if s.has(name):
            v = s[name]
            _refuse(s, ~(v > 0) | ~np.isfinite(v), name, v,
                    "diameters and masses must be positive")
    for name in ("x", "y", "z", "xu", "yu", "zu", "vx", "vy", "vz", *STRESS_COLUMNS):
        if s.has(name):
            v = s[name]
            _refuse(s, ~np.isfinite(v), name, v,
                    "positions, velocities and stresses must be finite")


def _z_extent(s: Snapshot) -> tuple[float, float]:
    _check_grains(s)
    z = s["z"] if s.has("z") or not s.has("zu") else s["zu"]
    r = 0.5 * _diameters(s)
    return float(np.min(z - r)), float(np.max(z + r))


# --- where the snapshots come from ---------------------------------------------------
class _Source:
    """Snapshots by index: held in memory, or read from dump files one at a time."""

    def __init__(self, snapshots: Sequence[Snapshot] | None = None,
                 locations: Sequence[SnapshotLocation] | None = None) -> None:
        self.snapshots = snapshots
        self.locations = locations
        self._cached: tuple[int, Snapshot] | None = None

    def __len__(self) -> int:
        return len(self.snapshots if self.snapshots is not None else self.locations or ())

    def timestep(self, k: int) -> int:
        if self.snapshots is not None:
            return int(self.snapshots[k].timestep)
        assert self.locations is not None
        return self.locations[k].timestep

    def load(self, k: int, keep: bool = False) -> Snapshot:
        """Snapshot ``k``; with ``keep`` it stays cached for the next ``load(k)``."""
        if self.snapshots is not None:
            return self.snapshots[k]
        if self._cached is not None and self._cached[0] == k:
            snap = self._cached[1]
            if not keep:
                self._cached = None
            return snap
        assert self.locations is not None
        snap = read_snapshot(self.locations[k])
        self._cached = (k, snap) if keep else None
        return snap

    def extent(self, k: int) -> tuple[float, float]:
        """Lowest grain bottom and highest grain top of snapshot ``k`` (checked)."""
        if self.snapshots is not None or (self._cached is not None and self._cached[0] == k):
            return _z_extent(self.load(k, keep=True))
        assert self.locations is not None
        return _z_extent(read_snapshot(self.locations[k], ("id", "z", "zu", "diameter",
                                                           "radius")))

    def forget(self) -> None:
        self._cached = None


@dataclass(frozen=True)
class _Setup:
    """What every window needs: the grains' constants, the grid, the kernel."""

    kernel: _Kernel
    averaged: tuple[str, ...]
    small: NDArray[np.bool_]
    volume: FloatArray
    mass: FloatArray
    ids: FloatArray | None
    first_step: int
    n_atoms: int
    has_stress: bool
    stress_includes_kinetic: bool
    want_z: bool


def _same_grains(s: Snapshot, setup: _Setup) -> None:
    if s.n_atoms != setup.n_atoms or (setup.ids is not None and not np.array_equal(
            s["id"], setup.ids)):
        raise InputError(f"timestep {s.timestep} holds other grains than timestep "
                         f"{setup.first_step}: coarse-graining needs the same grains "
                         "in every snapshot")


_QUANTITIES = ("V", "Vs", "m", "mu", "mv", "mw", "Vsu", "Vsv", "Vsw")


def _window(source: _Source, setup: _Setup, ks: Sequence[int], fields: bool
            ) -> dict[str, Any]:
    """Fields of the window of snapshots ``ks``: sums averaged over it, then ratios.

    Reads one snapshot at a time; of each it keeps its positions and velocities for the
    kinetic stress (and its heights for the displacement statistics). Without
    ``fields`` the snapshots are only checked (and their heights returned).
    """
    K = setup.kernel
    names = list(_QUANTITIES) + (["S" + c for c in STRESS_ORDER] if setup.has_stress
                                 else [])
    acc = K.zeros(len(names))
    kept: list[tuple[FloatArray, FloatArray]] = []
    zs: list[FloatArray] = []
    area = 1.0
    V, small, mass = setup.volume, setup.small, setup.mass
    Vs = V * small
    for n_read, k in enumerate(ks):
        s = source.load(k)
        _check_grains(s)
        _same_grains(s, setup)
        if setup.want_z:
            zs.append(np.array(s["z"]))
        if not fields:
            continue
        if n_read == 0:
            area = float(np.prod([s.lengths[_AXIS[a]] for a in setup.averaged])) \
                if setup.averaged else 1.0
        pos = _positions(s)
        vel = _velocity(s)
        sig = [s[c] for c in STRESS_COLUMNS] if setup.has_stress else []
        for i0 in range(0, s.n_atoms, _CHUNK):
            sl = slice(i0, i0 + _CHUNK)
            v, m = vel[sl], mass[sl]
            cols = [V[sl], Vs[sl], m, m * v[:, 0], m * v[:, 1], m * v[:, 2],
                    Vs[sl] * v[:, 0], Vs[sl] * v[:, 1], Vs[sl] * v[:, 2]]
            for j, c in enumerate(STRESS_ORDER if setup.has_stress else ()):
                col = sig[j][sl]
                if setup.stress_includes_kinetic:
                    # LAMMPS's S_ab = -m v_a v_b - W_ab: remove the full-velocity term;
                    # the kinetic stress is added below with the fluctuations only.
                    a, b = (_AXIS[ch] for ch in c)
                    col = col + m * v[:, a] * v[:, b]
                cols.append(col)
            K.spread(pos[sl], np.stack(cols, axis=1), acc, s.timestep,
                     s["id"][sl] if s.has("id") else None)
        if setup.has_stress:
            kept.append((pos, vel))
        del s, sig
    out: dict[str, Any] = {"z": zs, "steps": [source.timestep(k) for k in ks]}
    if not fields:
        return out
    n = len(ks)
    S = dict(zip(names, (f / area / n for f in K.fields(acc)), strict=True))
    del acc
    with np.errstate(invalid="ignore", divide="ignore"):
        Phi = S["V"]
        phi_s = S["Vs"] / Phi
        mean = [S["mu"] / S["m"], S["mv"] / S["m"], S["mw"] / S["m"]]
        q = [(S[k] - S["Vs"] * mean[i]) / Phi for i, k in enumerate(("Vsu", "Vsv", "Vsw"))]
    out.update({"solids_fraction": Phi, "phi_s": phi_s, "u": mean[0], "v": mean[1],
                "w": mean[2], "q_s_x": q[0], "q_s_y": q[1], "q_s_z": q[2]})
    if setup.has_stress:
        interp = [_interpolator(f, list(K.axes)) for f in mean]
        kin_acc = K.zeros(len(STRESS_ORDER))
        pairs = [tuple(_AXIS[ch] for ch in c) for c in STRESS_ORDER]
        for (pos, vel), k in zip(kept, ks, strict=True):
            for i0 in range(0, pos.shape[0], _CHUNK):
                sl = slice(i0, i0 + _CHUNK)
                at = np.stack([f(pos[sl]) for f in interp], axis=1)
                fl = vel[sl] - at
                m = mass[sl]
                vals = np.stack([m * fl[:, a] * fl[:, b] for a, b in pairs], axis=1)
                K.spread(pos[sl], vals, kin_acc, source.timestep(k),
                         setup.ids[sl] if setup.ids is not None else None)
        kin = {c: -f / area / n for c, f in zip(STRESS_ORDER, K.fields(kin_acc),
                                                 strict=True)}
        for c in STRESS_ORDER:
            # The per-atom value is stress x volume: its kernel sum is already a stress.
            out["T_" + c] = S["S" + c] + kin[c]
        out["p"] = -(out["T_xx"] + out["T_yy"] + out["T_zz"]) / 3.0
        out["p_kinetic"] = -(kin["xx"] + kin["yy"] + kin["zz"]) / 3.0
    return out


def _interpolator(field: FloatArray, axes: list[_Axis]) -> Any:
    """Multilinear interpolation of a grid field at grain positions (periodic axes wrap)."""
    from scipy.interpolate import RegularGridInterpolator

    grid_nodes, values = [], field
    for k, a in enumerate(axes):
        if a.period is not None:
            h = a.nodes[1] - a.nodes[0]
            ext = np.concatenate([[a.nodes[0] - h], a.nodes, [a.nodes[-1] + h]])
            values = np.concatenate([np.take(values, [-1], axis=k), values,
                                     np.take(values, [0], axis=k)], axis=k)
            grid_nodes.append(ext)
        else:
            grid_nodes.append(a.nodes)
    values = np.where(np.isfinite(values), values, 0.0)
    f = RegularGridInterpolator(grid_nodes, values, method="linear")

    def at(pos: FloatArray) -> FloatArray:
        pts = []
        for a in axes:
            x = pos[:, _AXIS[a.name]]
            if a.period is not None:
                h = a.nodes[1] - a.nodes[0]
                x0 = a.nodes[0] - 0.5 * h
                x = x0 + (x - x0) % a.period
            else:
                x = np.clip(x, a.nodes[0], a.nodes[-1])
            pts.append(x)
        return np.asarray(f(np.stack(pts, axis=1)))

    return at


# --- running the windows, in this process or in several ------------------------------
_WORK: tuple[_Source, _Setup] | None = None  # what forked workers inherit


def _extent_task(k: int) -> tuple[float, float]:
    assert _WORK is not None
    return _WORK[0].extent(k)


def _window_task(task: tuple[list[int], bool]) -> dict[str, Any]:
    assert _WORK is not None
    return _window(_WORK[0], _WORK[1], task[0], task[1])


def _run(fn: Any, tasks: Sequence[Any], jobs: int) -> Iterator[Any]:
    """``fn`` over ``tasks``, results in order; forked workers if ``jobs > 1``.

    At most ``2 jobs`` tasks are in flight, so finished results wait in memory only
    while an earlier one is still running.
    """
    if not fork_is_safe(jobs) or len(tasks) < 2:
        for t in tasks:
            yield fn(t)
        return
    import multiprocessing as mp
    from collections import deque
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)),
                             mp_context=mp.get_context("fork")) as pool:
        pending: deque[Any] = deque()
        it = iter(tasks)
        for t in it:
            pending.append(pool.submit(fn, t))
            if len(pending) >= 2 * jobs:
                break
        while pending:
            result = pending.popleft().result()
            for t in it:
                pending.append(pool.submit(fn, t))
                break
            yield result


class _Displacements:
    """:func:`mean_square_displacement` fed one snapshot at a time.

    Holds the heights (8 bytes per grain) and height bins (2 bytes) of the last
    ``max_lag`` snapshots, not the record.
    """

    def __init__(self, n_snap: int, *, start: float, max_lag: int, bin_width: float,
                 z_range: tuple[float, float]) -> None:
        self.k0 = min(int(start * n_snap), n_snap - 2)
        m = n_snap - self.k0
        self.lags = np.arange(1, min(max_lag, m - 1) + 1)
        lo, hi = z_range
        self.nb = max(1, int(round((hi - lo) / bin_width)))
        self.edges = np.linspace(lo, hi, self.nb + 1)
        self.cnt = np.zeros((self.lags.size, self.nb))
        self.s1 = np.zeros((self.lags.size, self.nb))
        self.s2 = np.zeros((self.lags.size, self.nb))
        self.ring: list[tuple[FloatArray, NDArray[np.int16]]] = []
        self.k = 0
        self.bin_type = np.int16 if self.nb < 2**15 else np.int32

    def add(self, z: FloatArray) -> None:
        k, self.k = self.k, self.k + 1
        if k < self.k0:
            return
        nb = self.nb
        b = np.clip(np.searchsorted(self.edges, z, side="right") - 1, 0, nb - 1)
        for j, lag in enumerate(self.lags):
            if lag > len(self.ring):
                break
            zs, bs = self.ring[-lag]
            bi = bs.astype(np.intp)
            dz = z - zs
            self.cnt[j] += np.bincount(bi, minlength=nb)
            self.s1[j] += np.bincount(bi, weights=dz, minlength=nb)
            self.s2[j] += np.bincount(bi, weights=dz * dz, minlength=nb)
        self.ring.append((np.asarray(z), b.astype(self.bin_type)))
        if len(self.ring) > self.lags.size:
            self.ring.pop(0)

    def result(self) -> dict[str, Any]:
        with np.errstate(invalid="ignore", divide="ignore"):
            msd = self.s2 / self.cnt - (self.s1 / self.cnt) ** 2
        msd = np.where(self.cnt > 0, msd, np.nan)
        return {"lag": self.lags, "z": 0.5 * (self.edges[:-1] + self.edges[1:]), "msd": msd,
                "count": self.cnt[0] if self.lags.size else np.zeros(self.nb),
                "start_index": self.k0}


# --- coarse-graining -----------------------------------------------------------------
def coarse_grain(
    snapshots: Sequence[Snapshot],
    *,
    run: Mapping[str, Any] | None = None,
    small_types: Sequence[int] | None = None,
    kernel: str = "gaussian",
    width: float | None = None,
    spacing: float | None = None,
    z_range: tuple[float, float] | None = None,
    grid: Sequence[int] | None = None,
    window: int = 1,
    stress_includes_kinetic: bool | None = None,
    grain_density: float | None = None,
    gravity: float | None = None,
    msd_from: float | None = 0.5,
    msd_max_lag: int = 40,
    cutoff: float | None = GAUSSIAN_CUTOFF,
    jobs: int = 1,
) -> xr.Dataset:
    """Continuum fields of a sequence of snapshots, in the schema of ``segen budget``.

    :func:`coarse_grain_dumps` does the same from dump files, reading one snapshot at
    a time; this function takes snapshots already in memory.

    Parameters
    ----------
    snapshots : sequence of Snapshot
        From :func:`segen.dem.dump.read_dump`, sorted by timestep; the same grains in
        each (flowing grains only).
    run : mapping, optional
        The run's ``run.json``: SI scales (:meth:`Units.from_run`), ``timestep``,
        ``small_types``, ``grain_density``, ``gravity``, ``d_s``, ``d_l``. Without it
        the dump is taken as SI and ``grain_density``, ``gravity`` must be given.
    small_types : sequence of int, optional
        Atom types of the small species (overrides the diameter clustering and
        ``run["small_types"]``).
    kernel : {"gaussian", "lucy"}
        Coarse-graining kernel (module notes).
    width : float, optional
        Kernel standard deviation [run length units]; default half the large diameter.
    spacing : float, optional
        Node spacing along z [run length units]; default a quarter of the width.
    z_range : (float, float), optional
        Extent of the z grid [run length units]; default from the lowest grain bottom
        to the highest grain top over all snapshots.
    grid : sequence of int, optional
        ``(nx, nz)`` or ``(nx, ny, nz)`` for 2-D/3-D fields on the periodic box; default
        a profile along z averaged over x and y.
    window : int
        Snapshots averaged into one output time (non-overlapping blocks; the last,
        incomplete block is dropped).
    stress_includes_kinetic : bool, optional
        Whether the dump's per-atom stress holds LAMMPS's kinetic term ``-m v v``
        (``compute stress/atom`` with no keyword, the default: True) or only the
        virial (``pair`` or ``virial`` keywords). Default: read from the
        ``compute stress/atom`` command recorded in ``run["dump"]["stress"]``.
    grain_density, gravity : float, optional
        Intrinsic grain density [kg m-3] and gravity [m s-2] for dumps without
        ``run``; with ``run`` the SI values are its ``si_*`` entries.
    msd_from : float or None
        Fraction of the run after which the z-displacement statistics for the
        diffusivity are collected (:func:`mean_square_displacement`); None: none.
    msd_max_lag : int
        Largest lag, in snapshots, of those statistics.
    cutoff : float or None
        Where the Gaussian kernel is cut [widths] (default 4, at least 3); None or inf:
        not cut (every grain then reaches every node, which costs time, not memory). See
        :func:`gaussian_cut_error` for what the cut changes. The Lucy kernel has
        compact support and is never cut.
    jobs : int
        Worker processes over the windows (each holds one window's snapshots).

    Returns
    -------
    xarray.Dataset
        Coordinates ``z`` (up) [m], ``time`` [s] (and ``x``, ``y`` [m] on a grid);
        ``solids_fraction``, ``phi_s`` [1], ``u``, ``v``, ``w`` [m s-1], ``q_s_x``,
        ``q_s_y``, ``q_s_z`` [m s-1], and, where the dump has stress columns, ``p``,
        ``T_xx``, ``T_yy``, ``T_zz``, ``T_xy``, ``T_xz``, ``T_yz`` [Pa] with the
        kinetic parts ``p_kinetic`` [Pa]; attributes ``grain_density``, ``gravity``,
        ``d_s``, ``d_l``, ``periodic`` and how the units were converted.

    Raises
    ------
    segen.core.errors.InputError
        For bad input, among them a snapshot with a repeated atom id, a grain with a
        diameter or mass that is not positive, or a non-finite position, velocity or
        stress (the message names the timestep and the atom id).
    """
    if not snapshots:
        raise InputError("no snapshots to coarse-grain")
    return _coarse_grain(_Source(snapshots=snapshots), run=run, small_types=small_types,
                         kernel=kernel, width=width, spacing=spacing, z_range=z_range,
                         grid=grid, window=window,
                         stress_includes_kinetic=stress_includes_kinetic,
                         grain_density=grain_density, gravity=gravity, msd_from=msd_from,
                         msd_max_lag=msd_max_lag, cutoff=cutoff, jobs=jobs)


#: Fields of one output time, an upper bound (phi_s, solids fraction, velocities,
#: stresses of both species and the mixture, ...), for the memory estimate.
_FIELDS_BOUND = 32


def _available_memory() -> int | None:
    """Memory this machine can give now [bytes] (Linux ``MemAvailable``), else None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _check_grid_memory(n_nodes: int, n_times: int, width: float, spacing: float) -> None:
    """Refuse a grid whose fields cannot fit in memory, before anything is computed.

    The fields are ``n_nodes`` values per field and output time (float64), held about
    three times over at the end; a width or spacing far below the grains' size
    (``--width 1e-6`` in a run with d_l = 1) asks for tens of GiB, which would end in
    the out-of-memory killer, not in a result.
    """
    # the fields exist about three times at the end: the windows' results, the Dataset
    # stacked from them, and the copy that netCDF writing makes
    need = 3 * 8 * _FIELDS_BOUND * n_nodes * max(n_times, 1)
    have = _available_memory()
    if have is not None and need > have:
        raise InputError(f"--width {width:.3g} / --spacing {spacing:.3g} give {n_nodes:,} grid "
                         f"nodes: the fields of {max(n_times, 1)} output time(s) would need "
                         f"about {need / 2**30:.1f} GiB, more than the {have / 2**30:.1f} GiB "
                         "of memory available; choose a larger --width or --spacing (in the "
                         "dump's length units), a --z-range or fewer --grid nodes")


def coarse_grain_dumps(paths: str | Path | Sequence[str | Path], **options: Any
                       ) -> xr.Dataset:
    """:func:`coarse_grain` of dump files, read one snapshot at a time.

    The files are indexed (:func:`segen.dem.dump.index_dump`: sorted by timestep, a
    timestep written twice kept once), then, without ``z_range``, read once for the
    grains' heights and diameters alone (the extent of the grid), then once in full,
    one window after another. Memory: one snapshot (a window's positions and
    velocities, 48 bytes a grain per snapshot), the grid's fields, and the last
    ``msd_max_lag`` heights for the displacement statistics; with ``jobs`` the workers
    each hold one window.

    Parameters
    ----------
    paths : path or sequence of paths
        Dump files.
    **options
        As for :func:`coarse_grain`.
    """
    return _coarse_grain(_Source(locations=index_dump(paths)), **options)


def gaussian_cut_error(cutoff: float, spacing: float | None = None) -> float:
    """Bound on the fraction of a grain's Gaussian kernel that the cut moves [1].

    Cutting the Gaussian at ``cutoff`` widths and normalising it again on the grid
    moves, per axis, the kernel's mass beyond the cut, ``eps = erfc(cutoff/sqrt 2)`` of
    the grain's total (6.3e-5 at 4 widths, 2.7e-3 at 3), back inside it. On a grid of
    node ``spacing`` (in widths) the mass beyond the cut is that of the nodes beyond
    it, at most ``erfc((cutoff - spacing)/sqrt 2)`` (the kernel decreases away from the
    grain); that is returned when ``spacing`` is given.

    The grid integral of ``|F_cut - F_uncut|`` of a field ``F = sum q_i K_i`` is then at
    most ``2 eps sum |q_i|`` per resolved axis (exactly ``2 eps_i`` per grain: the
    ``eps_i`` removed and the same re-added inside). Where the grains are spread
    evenly over the kernel's reach the two fields differ by about ``eps`` relatively;
    more, relatively, only where the field itself is of the order of the tails
    (within a few widths of the edge of the packing).
    """
    c = float(cutoff) - (0.0 if spacing is None else float(spacing))
    return math.erfc(max(c, 0.0) / math.sqrt(2.0))


def _coarse_grain(
    source: _Source,
    *,
    run: Mapping[str, Any] | None = None,
    small_types: Sequence[int] | None = None,
    kernel: str = "gaussian",
    width: float | None = None,
    spacing: float | None = None,
    z_range: tuple[float, float] | None = None,
    grid: Sequence[int] | None = None,
    window: int = 1,
    stress_includes_kinetic: bool | None = None,
    grain_density: float | None = None,
    gravity: float | None = None,
    msd_from: float | None = 0.5,
    msd_max_lag: int = 40,
    cutoff: float | None = GAUSSIAN_CUTOFF,
    jobs: int = 1,
) -> xr.Dataset:
    global _WORK
    n_snap = len(source)
    if int(window) != window or window < 1:
        raise InputError(f"--window {window!r} must be a positive integer")
    if n_snap < window:
        raise InputError(f"--window {window} exceeds the {n_snap} snapshots")
    if int(jobs) != jobs or jobs < 1:
        raise InputError(f"--jobs {jobs!r} must be a positive integer")
    if cutoff is not None and not (cutoff >= 3.0):
        raise InputError(f"--cutoff {cutoff!r}: cut the Gaussian at 3 widths or more "
                         "(4 is the default)")
    run = dict(run or {})
    units = Units.from_run(run) if run else Units()
    if run:
        rho_si = float(run["si_density_kg_m3"])
        g_si = float(run["si_gravity_m_s2"])
    else:
        if grain_density is None or gravity is None:
            raise InputError("without run.json give the grain density and gravity "
                             "(--grain-density, --gravity)")
        rho_si, g_si = float(grain_density), float(gravity)
    first = source.load(0, keep=True)
    _check_grains(first)
    ids = first["id"] if first.has("id") else None
    if small_types is None and run.get("small_types"):
        small_types = [int(t) for t in run["small_types"]]
    small = small_species(first, small_types)
    d = _diameters(first)
    d_s = float(np.median(d[small]))
    d_l = float(np.median(d[~small])) if (~small).any() else d_s
    volume = math.pi / 6.0 * d**3
    # With the dump's mass column the grain density of the run is implied; without it
    # masses are rho V with the run's (LJ) density.
    if first.has("mass"):
        mass = first["mass"]
    elif run:
        mass = float(run["grain_density"]) * volume
    else:
        mass = (rho_si / units.density) * volume
    if stress_includes_kinetic is None:
        stress_includes_kinetic = _stress_has_kinetic(run)
    width = 0.5 * d_l if width is None else float(width)
    spacing = 0.25 * width if spacing is None else float(spacing)
    if not (spacing > 0 and width > 0):
        raise InputError("--width and --spacing must be positive")
    _WORK = (source, None)  # type: ignore[assignment]
    try:
        if z_range is None:
            # the grid spans every snapshot: read the heights and diameters first
            ext = list(_run(_extent_task, range(n_snap), jobs))
            lo = min(e[0] for e in ext)
            hi = max(e[1] for e in ext)
        else:
            lo, hi = float(z_range[0]), float(z_range[1])
            if not hi > lo:
                raise InputError(f"--z-range {lo} {hi}: the top must exceed the bottom")
    finally:
        _WORK = None
    n_z = max(3, int(round((hi - lo) / spacing)) + 1)
    counts = _parse_grid(grid, n_z)
    # before any array of the grid's size exists (a linspace of 10^9 nodes is 8 GB)
    _check_grid_memory(math.prod(counts.values()), n_snap // window, width, spacing)
    z_nodes = np.linspace(lo, hi, n_z)
    box = first.box
    axes: list[_Axis] = []
    for name, n in counts.items():
        if name == "z":
            if n != z_nodes.size:  # --grid gives the z count itself
                if n < 3:
                    raise InputError("--grid: z needs at least 3 nodes")
                z_nodes = np.linspace(lo, hi, n)
            axes.append(_Axis("z", z_nodes, None))
        else:
            a0, a1 = box[_AXIS[name]]
            L = a1 - a0
            if n < 3:
                raise InputError(f"--grid: {name} needs at least 3 nodes")
            axes.append(_Axis(name, a0 + (np.arange(n) + 0.5) * L / n, float(L)))
    averaged = tuple(a for a in "xy" if a not in counts)
    has_stress = first.has(*STRESS_COLUMNS)
    dt = float(run.get("timestep", 1.0))
    want_msd = msd_from is not None and n_snap >= 3 and counts == {"z": n_z}
    setup = _Setup(_Kernel.build(axes, kernel, width, cutoff), averaged, small, volume,
                   mass, ids, int(first.timestep), int(first.n_atoms), has_stress,
                   bool(stress_includes_kinetic), want_msd)
    lengths = first.lengths
    small_type_list = (sorted({int(t) for t in first["type"][small]})
                       if first.has("type") else [])
    del first, d
    msd_acc = (_Displacements(n_snap, start=float(msd_from or 0.0), max_lag=msd_max_lag,
                              bin_width=0.5 * d_l, z_range=(lo, hi)) if want_msd else None)

    n_win = n_snap // window
    shape = setup.kernel.shape
    tasks = [(list(range(w * window, (w + 1) * window)), True) for w in range(n_win)]
    # the snapshots after the last full window are still checked (and give heights)
    tasks += [([k], False) for k in range(n_win * window, n_snap)]
    if fork_is_safe(jobs):
        source.forget()  # the workers read their own snapshots
        _warm_up()
    acc: dict[str, list[FloatArray]] = {}
    times: list[float] = []
    steps: list[float] = []
    _WORK = (source, setup)
    try:
        for res in _run(_window_task, tasks, jobs):
            if msd_acc is not None:
                for z in res["z"]:
                    msd_acc.add(z)
            if "solids_fraction" not in res:
                continue
            for k, v in res.items():
                if k not in ("z", "steps"):
                    acc.setdefault(k, []).append(v)
            steps.append(float(np.mean(res["steps"])))
            times.append(steps[-1] * dt * units.time)
    finally:
        _WORK = None
        source.forget()
    dims = ("time",) + tuple(a.name for a in axes)
    coords: dict[str, Any] = {"time": ("time", np.asarray(times), {
        "units": "s", "long_name": "time (mean of the window's snapshots)"})}
    coords["timestep"] = ("time", np.asarray(steps), {"units": "1",
                          "long_name": "LAMMPS step (mean of the window's snapshots)"})
    for a in axes:
        lname = {"z": "height above the grid's bottom, up", "x": "streamwise position",
                 "y": "spanwise position"}[a.name]
        coords[a.name] = (a.name, (a.nodes - (lo if a.name == "z" else 0.0)) * units.length,
                          {"units": "m", "long_name": lname})
    out = xr.Dataset(coords=coords)
    L_ = units.length
    specs = {
        "solids_fraction": (1.0, "1", "solids volume fraction Phi"),
        "phi_s": (1.0, "1", "small-grain concentration phi_s = Phi_s / Phi"),
        "u": (units.velocity, "m s-1", "mixture velocity, x"),
        "v": (units.velocity, "m s-1", "mixture velocity, y"),
        "w": (units.velocity, "m s-1", "mixture velocity, z (up)"),
        "q_s_x": (units.velocity, "m s-1", "small-grain flux relative to the mixture, x: "
                  "phi_s (u_s - u)"),
        "q_s_y": (units.velocity, "m s-1", "small-grain flux relative to the mixture, y"),
        "q_s_z": (units.velocity, "m s-1", "small-grain flux relative to the mixture, z "
                  "(up)"),
    }
    if has_stress:
        specs["p"] = (units.stress, "Pa", "pressure -tr(T)/3")
        specs["p_kinetic"] = (units.stress, "Pa", "kinetic part of the pressure")
        for c in ("xx", "yy", "zz", "xy", "xz", "yz"):
            specs[f"T_{c}"] = (units.stress, "Pa", f"stress T_{c} (tension positive; "
                               "contact + kinetic)")
    for name, (scale, unit, lname) in specs.items():
        data = np.asarray(acc[name]).reshape((n_win,) + shape) * scale
        out[name] = (dims, data, {"units": unit, "long_name": lname})
    out["n_snapshots"] = ("time", np.full(n_win, window), {
        "units": "1", "long_name": "snapshots averaged in the window"})
    if msd_acc is not None:
        msd = msd_acc.result()
        # lags are counted in snapshots: in time, the steps between snapshots x dt
        step_gap = float(np.median(np.diff([source.timestep(k) for k in range(n_snap)])))
        out = out.assign_coords(lag=("lag", msd["lag"] * step_gap * dt * units.time,
                                     {"units": "s", "long_name": "lag"}),
                                z_msd=("z_msd", (msd["z"] - lo) * L_,
                                       {"units": "m", "long_name": "bin centre of the "
                                        "grains' starting height"}))
        out["msd_z"] = (("lag", "z_msd"), msd["msd"] * L_**2, {
            "units": "m2", "long_name": "variance of the z displacement over a lag, grains "
            "binned by their starting height"})
        out["msd_count"] = ("z_msd", msd["count"], {
            "units": "1", "long_name": "grain-start pairs per bin and lag"})
        out.attrs["msd_from_time"] = float(source.timestep(msd["start_index"]) * dt
                                           * units.time)
    lx, ly = lengths[0] * L_, lengths[1] * L_
    cut = setup.kernel.reach
    out.attrs.update({
        "title": "coarse-grained discrete-element fields",
        "grain_density": rho_si,
        "gravity": g_si,
        "d_s": d_s * L_,
        "d_l": d_l * L_,
        "size_ratio": d_l / d_s,
        "periodic": " ".join(averaged) if averaged else "",
        "Lx": float(lx),
        "Ly": float(ly),
        "z_origin": float(lo * L_),
        "z_origin_note": "z = 0 is the grid's bottom, at this height of the dump's frame "
                         "[m]",
        "kernel": kernel,
        "kernel_width": width * L_,
        "kernel_cutoff": float(cut / width) if math.isfinite(cut) else 0.0,
        "kernel_note": "kernel standard deviation [m]; kernel_cutoff: where it ends "
                       "[widths] (0: not cut; the Lucy kernel's own support is "
                       "3.24 widths); each grain's kernel normalised on the grid (exact "
                       "mass conservation)",
        "window_snapshots": int(window),
        "snapshots": int(n_snap),
        "n_grains": int(setup.n_atoms),
        "n_small": int(small.sum()),
        "small_types": json.dumps(small_type_list),
        "stress_includes_kinetic": int(bool(stress_includes_kinetic)),
        "units_conversion": units.description,
        "si_velocity_scale": units.velocity,
        "si_stress_scale": units.stress,
        "si_time_scale": units.time,
        "si_length_scale": units.length,
    })
    return out


def _warm_up() -> None:
    """Compile the kernel before forking, so that the workers do not each load it."""
    K = _Kernel.build([_Axis("z", np.linspace(0.0, 1.0, 5), None)], "gaussian", 0.2, 4.0)
    K.spread(np.full((1, 3), 0.5), np.ones((1, 1)), K.zeros(1), 0, None)


def _stress_has_kinetic(run: Mapping[str, Any]) -> bool:
    """Whether ``compute stress/atom`` had its kinetic term, from ``run.json``.

    ``compute ID group stress/atom temp-ID keyword ...`` includes every term when no
    keyword is given and only the named ones otherwise (``ke`` is the kinetic term).
    The engine records the command in ``run["dump"]["stress"]``; without a record the
    LAMMPS default (all terms) is assumed.
    """
    text = str(run.get("dump", {}).get("stress", "")) if isinstance(run.get("dump"), dict) \
        else ""
    m = re.search(r"stress/atom\s+\S+((?:\s+(?:ke|pair|bond|angle|dihedral|improper|kspace|"
                  r"fix|virial))*)", text)
    if m is None:
        return True
    keywords = m.group(1).split()
    return not keywords or "ke" in keywords


def mean_square_displacement(
    snapshots: Sequence[Snapshot],
    *,
    start: float = 0.5,
    max_lag: int = 40,
    bin_width: float = 1.0,
    z_range: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Variance of the grains' z displacement against lag, binned by starting height.

    ``sigma^2(lag, z) = < (dz - <dz>)^2 >`` over the grains whose height at the start of
    the lag is in the bin, averaged over all start snapshots from ``start`` on; the mean
    drift ``<dz>`` (segregation, dilation) is removed so that only the dispersion is
    left. For shear-induced diffusion ``sigma^2 = 2 D lag`` once the lag exceeds the
    velocity-correlation time (Utter & Behringer 2004, Phys. Rev. E 69, 031308).

    Parameters
    ----------
    snapshots : sequence of Snapshot
        Same grains, sorted by id, in time order (equal intervals).
    start : float
        Fraction of the snapshots skipped before the statistics start [1].
    max_lag : int
        Largest lag [snapshots].
    bin_width : float
        Width of the height bins [length units of the run].
    z_range : (float, float), optional
        Extent binned; default the range of the grains' heights.

    Returns
    -------
    dict
        ``lag`` [snapshots, int], ``z`` bin centres, ``msd`` (lag, bin) [length^2],
        ``count`` (bin) start pairs at the first lag, ``start_index``.
    """
    n = len(snapshots)
    k0 = min(int(start * n), n - 2)
    z = np.stack([s["z"] for s in snapshots[k0:]])
    lo, hi = z_range if z_range is not None else (float(z.min()), float(z.max()))
    nb = max(1, int(round((hi - lo) / bin_width)))
    edges = np.linspace(lo, hi, nb + 1)
    m = z.shape[0]
    lags = np.arange(1, min(max_lag, m - 1) + 1)
    msd = np.full((lags.size, nb), np.nan)
    count = np.zeros(nb)
    for j, lag in enumerate(lags):
        dz = (z[lag:] - z[:-lag]).ravel()
        zs = z[:-lag].ravel()
        b = np.clip(np.searchsorted(edges, zs, side="right") - 1, 0, nb - 1)
        cnt = np.bincount(b, minlength=nb).astype(float)
        s1 = np.bincount(b, weights=dz, minlength=nb)
        s2 = np.bincount(b, weights=dz * dz, minlength=nb)
        with np.errstate(invalid="ignore", divide="ignore"):
            msd[j] = s2 / cnt - (s1 / cnt) ** 2
        if j == 0:
            count = cnt
    return {"lag": lags, "z": 0.5 * (edges[:-1] + edges[1:]), "msd": msd, "count": count,
            "start_index": k0}
