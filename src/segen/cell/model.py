"""The shear cell: coupled momentum and segregation in finite volumes.

This is the only place where the closures meet the grid (paper section 4,
eq. ``nseg``, solved in dimensional form: ``docs/model.md``, section 1)::

    rho Phi du/dt = d tau / dz,          tau = mubar(I, phi) p sign(du/dz)
    dphi/dt = -dJ/dz,                    J = -f phi (1 - phi) - D dphi/dz

Unknowns are cell averages of ``uh = u/u0`` and ``phi``, interleaved
``y = [uh_0, phi_0, uh_1, phi_1, ...]`` so the Jacobian is banded (3 sub- and 3
super-diagonals); time is ``th = t u0 / h``. Stresses and fluxes live at faces
(:meth:`ShearCell.face_quantities`), and the right-hand side and the energy budgets
are both built from them. The Jacobian is assembled as the divergence of the
face-flux derivatives, so its column sums for phi vanish and ``int phi dz`` is
conserved to round-off by the Newton iterations.

Walls: ``u(0) = 0``; top ``u(h) = u0`` (``"velocity"``) or ``tau(h) = mu0 p0``
(``"stress"``); zero total segregation flux at both. At a wall face the velocity
gradient is taken across the half cell, ``(u_wall - u_adjacent) / (dz/2)``, and phi
is that of the adjacent cell.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from segen.cell.grid import Grid
from segen.cell.options import INITIAL_STATES
from segen.core.errors import InputError
from segen.core.jit import jit
from segen.laws.numbers import ReferenceState
from segen.laws.parameters import Parameters
from segen.laws.rheology import (
    FrictionConstants,
    bidisperse_friction_law,
    bidisperse_friction_slope,
    friction_constants,
    friction_derivative_scalar,
    friction_scalar,
    inertial_number_law,
)
from segen.laws.segregation import (
    DiffusivityLaws,
    VelocityLaws,
    evaluate_diffusivity,
    evaluate_velocity,
    law_inputs,
    mean_diameter_law,
    mean_diameter_slope,
    segregation_diffusion_ratio,
    segregation_function_law,
)

if TYPE_CHECKING:  # scipy.sparse only for scipy's integrators (start-up time)
    import scipy.sparse as sp

__all__ = [
    "ShearCell", "pressure_profile", "FaceQuantities", "FaceDerivatives", "KernelInputs",
    "INITIAL_STATES",
    "STRESS_I_REG",
]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]

#: Start-from-rest regularisation of the stress (``docs/model.md``, section 3). At a face at
#: rest ``d tau / d gammadot`` is infinite and ``tau`` flips sign with ``gammadot``
#: within any tolerance (``mu(1e-30) = 0.16``), which stalls a stiff integrator. The
#: stress is evaluated as ``tau = mubar(I_e) p I / I_e`` with
#: ``I_e = sqrt(I^2 + I_reg^2)``: smooth and odd in ``gammadot``, with a finite (very
#: large) viscosity at rest. Where ``I >> I_reg`` the relative change of ``tau`` is
#: ``(I_reg / I)^2 / 2``: 5e-15 at the smallest steady I of the paper's runs (1e-3).
STRESS_I_REG = 1e-10


class KernelInputs(NamedTuple):
    """Everything the compiled kernels need besides the state, by name (SI units).

    Built once by :class:`ShearCell` (:attr:`ShearCell.kernel_inputs`) and passed, as
    this record, to :func:`_face_kernel`, :func:`_rhs_kernel`, :func:`_jacobian_kernel`,
    the energetics and the compiled run loop; numba compiles it as a named tuple, so
    compiled code reads ``k_in.dz`` and no field is found by its position. Every
    choice of closure laws gives the same record type, so the kernels are compiled
    once for all (:class:`segen.laws.segregation.VelocityLaws`).

    Attributes
    ----------
    velocity_top : bool
        True for a prescribed top velocity u(h) = u0, False for a prescribed stress.
    stress_top : float
        Top-wall stress mu0 p0 of a stress top [Pa].
    u0 : float
        Plate velocity, the velocity scale [m s-1].
    dz : float
        Cell width [m].
    i_reg : float
        ``I_reg`` of the start-from-rest regularisation [1] (:data:`STRESS_I_REG`).
    a_u : float
        ``h / (rho Phi u0^2)``: ``duh/dth = a_u dtau/dz`` [m Pa-1].
    a_phi : float
        ``h / u0``: ``dphi/dth = -a_phi dJ/dz`` [s].
    d_large : float
        Large-grain diameter d_l [m].
    size_ratio : float
        R = d_l / d_s [1].
    chi_mu : float
        Frictional asymmetry of the mixture [1].
    pressure : ndarray
        Face pressures p [Pa], shape (N + 1,).
    sqrt_rho_p : ndarray
        ``sqrt(rho_* / p)`` at the faces [s m-1] (:func:`segen.laws.rheology.inertial_number_law`).
    friction : FrictionConstants
        The constants of mu(I) (:func:`segen.laws.rheology.friction_constants`).
    velocity_code, diffusivity_code : int
        Codes of the closure laws (:func:`segen.laws.segregation.law_inputs`).
    velocity_constants : VelocityLaws
        The constants of the segregation-velocity laws, the run's in its own record
        (named tuples, not arrays: the compiled loop keeps them in registers instead of
        reloading them from memory at every face, which halves its cost).
    diffusivity_constants : DiffusivityLaws
        The same for the diffusivity laws.
    """

    velocity_top: bool
    stress_top: float
    u0: float
    dz: float
    i_reg: float
    a_u: float
    a_phi: float
    d_large: float
    size_ratio: float
    chi_mu: float
    pressure: FloatArray
    sqrt_rho_p: FloatArray
    friction: FrictionConstants
    velocity_code: int
    velocity_constants: VelocityLaws
    diffusivity_code: int
    diffusivity_constants: DiffusivityLaws


class FaceQuantities(NamedTuple):
    """Stresses and fluxes at the N + 1 faces (SI units).

    Returned by :meth:`ShearCell.face_quantities` and, as a compiled named tuple, by
    the face kernel to the right-hand side, the Jacobian and the energetics.

    Fluxes are positive **upward** (along +z): ``J`` is the volume flux of small grains
    relative to the mixture, and ``dphi/dt = -dJ/dz``.

    Attributes
    ----------
    shear_rate : du/dz [s-1] (wall faces across the half cell; NaN at a stress top).
    phi : face concentration [1] (adjacent cell at the walls).
    dphi_dz : concentration gradient [m-1] (0 at the walls).
    pressure : p [Pa].
    inertial : I [1].
    stress : tau [Pa] (tau = mu0 p0 at a stress top).
    velocity_jump : u_right - u_left across each face [m s-1]; wall faces use the wall velocity.
    segregation_velocity : f [m s-1] (positive: small grains move down).
    diffusivity : D [m2 s-1].
    segregation_flux : ``-f phi (1 - phi)`` [m s-1] (0 at walls, which carry zero total flux).
    diffusive_flux : ``-D dphi/dz`` [m s-1] (0 at walls).
    """

    shear_rate: FloatArray
    phi: FloatArray
    dphi_dz: FloatArray
    pressure: FloatArray
    inertial: FloatArray
    stress: FloatArray
    velocity_jump: FloatArray
    segregation_velocity: FloatArray
    diffusivity: FloatArray
    segregation_flux: FloatArray
    diffusive_flux: FloatArray

    @property
    def total_flux(self) -> FloatArray:
        """``J = -f phi (1 - phi) - D dphi/dz`` [m s-1], upward; dphi/dt = -dJ/dz."""
        return self.segregation_flux + self.diffusive_flux


class FaceDerivatives(NamedTuple):
    """Derivatives of the face stress and flux that the analytic Jacobian needs.

    Attributes
    ----------
    stress_shear_rate : d tau / d gammadot [Pa s] (0 where undefined).
    stress_phi : d tau / d phi_f [Pa].
    flux_shear_rate : d J / d gammadot at fixed dphi/dz [m] (0 at walls).
    flux_phi : d J / d phi_f at fixed dphi/dz [m s-1] (0 at walls).
    """

    stress_shear_rate: FloatArray
    stress_phi: FloatArray
    flux_shear_rate: FloatArray
    flux_phi: FloatArray


def pressure_profile(parameters: Parameters, zh: ArrayLike) -> FloatArray:
    """Pressure ``p(zh)`` [Pa] at heights ``zh = z / h`` [1] (``docs/model.md``, section 1).

    ``"constant"``: ``p = p0``; ``"lithostatic"``: ``p = p0 + rho Phi g h (1 - zh)``,
    the plate's load plus the weight of the grains above.
    """
    m, c = parameters.material, parameters.cell
    zh = np.asarray(zh, dtype=np.float64)
    if c.pressure == "constant":
        return np.full_like(zh, c.p0)
    return c.p0 + m.grain_density * m.solids_fraction * m.gravity * parameters.depth * (1.0 - zh)


class ShearCell:
    """Finite-volume model of the sheared bidisperse layer.

    Parameters
    ----------
    parameters : Parameters
        Material, rheology, closures and cell.
    n_cells : int
        Number of cells N.
    stress_regularisation : float
        ``I_reg`` of the start-from-rest regularisation (see :data:`STRESS_I_REG`);
        0 gives the bare law.
    """

    bandwidth = (3, 3)  # (lower, upper) of the interleaved Jacobian

    def __init__(
        self,
        parameters: Parameters,
        n_cells: int = 200,
        stress_regularisation: float = STRESS_I_REG,
    ) -> None:
        if not stress_regularisation >= 0.0:
            raise InputError(
                f"stress_regularisation = {stress_regularisation!r} must be >= 0"
            )
        self.stress_regularisation = float(stress_regularisation)
        self.parameters = parameters
        #: The run's reference state and numbers (Fr, Pi, Pe...), computed once.
        self.reference: ReferenceState = ReferenceState.of(parameters)
        self.depth = parameters.depth
        self.grid = Grid(int(n_cells), self.depth)
        m, c = parameters.material, parameters.cell
        self.n_cells = self.grid.n_cells
        self.n_unknowns = 2 * self.n_cells
        self.u0 = c.u0
        self.velocity_top = c.top == "velocity"
        rho_bulk = m.grain_density * m.solids_fraction
        z = self.grid.faces
        self.pressure = pressure_profile(parameters, z / self.depth)
        # th-rate prefactors: duh/dth = a_u div(tau), dphi/dth = -a_phi div(J).
        self.a_u = self.depth / (c.u0**2 * rho_bulk)
        self.a_phi = self.depth / c.u0
        self._sqrt_rho_p = np.sqrt(m.grain_density / self.pressure)
        self._stress_top = c.mu0 * c.p0
        cl = parameters.closures
        vcode, vlaws = law_inputs("velocity", cl.segregation_velocity, parameters)
        dcode, dlaws = law_inputs("diffusivity", cl.diffusivity, parameters)
        #: The named inputs of the compiled kernels.
        self.kernel_inputs: KernelInputs = KernelInputs(
            velocity_top=self.velocity_top, stress_top=self._stress_top, u0=self.u0,
            dz=self.grid.dz, i_reg=self.stress_regularisation, a_u=self.a_u,
            a_phi=self.a_phi, d_large=m.d_large, size_ratio=m.size_ratio, chi_mu=m.chi_mu,
            pressure=self.pressure, sqrt_rho_p=self._sqrt_rho_p,
            friction=friction_constants(parameters.rheology),
            velocity_code=vcode, velocity_constants=vlaws,
            diffusivity_code=dcode, diffusivity_constants=dlaws,
        )

    # --- state --------------------------------------------------------------------
    def split(self, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(uh, phi)`` cell arrays from the interleaved state (views)."""
        y = np.asarray(y)
        return y[..., 0::2], y[..., 1::2]

    def join(self, uh: ArrayLike, phi: ArrayLike) -> FloatArray:
        """Interleaved state from cell arrays of ``uh`` and ``phi``."""
        uh, phi = np.broadcast_arrays(np.asarray(uh, float), np.asarray(phi, float))
        y = np.empty(uh.shape[:-1] + (2 * uh.shape[-1],))
        y[..., 0::2] = uh
        y[..., 1::2] = phi
        return y

    def initial_state(
        self, kind: str | ArrayLike | Callable[[FloatArray], ArrayLike] = "graded",
        phi_mean: float | None = None,
    ) -> FloatArray:
        """Layer at rest with a chosen concentration profile (paper section 4).

        Parameters
        ----------
        kind : str, array_like or callable
            ``"graded"`` (normally graded: small grains on top, interface at
            ``zh = 1 - phibar``), ``"mixed"`` (uniform phibar), ``"inverse"`` (small
            grains below, interface at ``zh = phibar``), an array of N cell values, or a
            callable of ``zh`` returning phi.
        phi_mean : float, optional
            Mean concentration phibar [1]; default ``cell.phi_mean``. For the step
            profiles the cut cell holds the fraction that makes the mean exact.
        """
        pbar = self.parameters.cell.phi_mean if phi_mean is None else float(phi_mean)
        if not 0.0 < pbar < 1.0:
            raise InputError(f"phi_mean = {pbar!r} is outside the allowed range (0, 1)")
        zh = self.grid.centres / self.depth
        unit = Grid(self.n_cells, 1.0)
        if isinstance(kind, str):
            if kind == "graded":
                phi = unit.cut_cell_step(1.0 - pbar, 0.0, 1.0)
            elif kind == "inverse":
                phi = unit.cut_cell_step(pbar, 1.0, 0.0)
            elif kind == "mixed":
                phi = np.full(self.n_cells, pbar)
            else:
                raise InputError(
                    f"initial state {kind!r} is not one of {', '.join(INITIAL_STATES)}, "
                    "an array of cell values or a function of zh"
                )
        else:
            phi = np.asarray(kind(zh) if callable(kind) else kind, dtype=float)
            if phi.shape != (self.n_cells,):
                raise InputError(
                    f"initial profile has shape {phi.shape}, expected ({self.n_cells},)"
                )
            if not np.all(np.isfinite(phi)) or phi.min() < 0.0 or phi.max() > 1.0:
                raise InputError("initial profile must be finite and within [0, 1]")
        return self.join(np.zeros(self.n_cells), phi)

    # --- face quantities ----------------------------------------------------------
    def face_quantities(self, y: ArrayLike) -> FaceQuantities:
        """Stresses and fluxes at all faces for the state ``y`` (SI units)."""
        return _face_kernel(np.asarray(y, dtype=np.float64), self.kernel_inputs,
                        False)[0]

    # --- evolution ------------------------------------------------------------------
    def rhs(self, t: float, y: FloatArray) -> FloatArray:
        """``dy/dth`` for the interleaved state (paper eq. ``nseg``, dimensional form).

        ``duh/dth = a_u (tau_{j+1/2} - tau_{j-1/2}) / dz`` and
        ``dphi/dth = a_phi (F_{j+1/2} - F_{j-1/2}) / dz`` with the face quantities of
        :meth:`face_quantities` (computed in :func:`_rhs_kernel`).
        """
        return _rhs_kernel(np.asarray(y, dtype=np.float64), self.kernel_inputs)

    def jacobian_banded(self, t: float, y: FloatArray) -> FloatArray:
        """Jacobian in LAPACK banded storage ``ab[u + i - j, j] = J[i, j]``, shape (7, 2N).

        Assembled as the divergence of the derivatives of the face stress and flux with
        respect to the unknowns of the two cells beside each face
        (:func:`_jacobian_kernel`).
        """
        return _jacobian_kernel(np.asarray(y, dtype=np.float64), self.kernel_inputs)

    @functools.cached_property
    def _jac_pattern(self) -> tuple[IndexArray, IndexArray, IndexArray]:
        """Rows, columns and band-storage rows of the Jacobian's nonzero entries [1].

        Only scipy's integrators need it (a sparse Jacobian), so it is made on first use.
        """
        n = self.n_unknowns
        lo, up = self.bandwidth
        rows, cols, slots = [], [], []
        for k in range(-up, lo + 1):  # k = i - j
            j = np.arange(max(0, -k), min(n, n - k))
            rows.append(j + k)
            cols.append(j)
            slots.append(np.full(j.size, up + k, dtype=np.intp))
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(slots)

    def jacobian(self, t: float, y: FloatArray) -> sp.csc_matrix:
        """Analytic Jacobian ``d rhs / d y`` as a sparse CSC matrix (banded pattern)."""
        ab = self.jacobian_banded(t, y)
        import scipy.sparse as sp

        r, c, s = self._jac_pattern
        n = self.n_unknowns
        return sp.csc_matrix((ab[s, c], (r, c)), shape=(n, n))

    def jacobian_sparsity(self) -> sp.csc_matrix:
        """The banded sparsity pattern (for finite-difference Jacobians)."""
        import scipy.sparse as sp

        r, c, _ = self._jac_pattern
        n = self.n_unknowns
        return sp.csc_matrix((np.ones(r.size), (r, c)), shape=(n, n))

    # --- diagnostics ----------------------------------------------------------------
    def cell_peclet(self) -> float:
        """Largest cell Péclet number ``max_phi (f / D) dz`` [1].

        For the default closures ``f / D = cB rho g S(phi) / (cA p)`` is largest at
        ``phi = 0`` and at the smallest pressure, p0 (both pressure modes). The
        concentration flux is centred; its discrete solution is monotone (and
        ``0 <= phi <= 1``) when this is at most 2. Other pairs of closures are
        evaluated through their registry laws at the reference shear rate, at p0 and
        on a grid of phi (which holds 0 and 1).
        """
        prm = self.parameters
        m, c, cl = prm.material, prm.cell, prm.closures
        if (cl.segregation_velocity, cl.diffusivity) == ("trewhela2021", "utter_behringer2004"):
            s_max = segregation_function_law.py_func(0.0, m.size_ratio, cl.cE)
            return float(s_max * self.grid.dz * segregation_diffusion_ratio(c.p0, prm))
        from segen.laws.segregation import DIFFUSIVITIES, SEGREGATION_VELOCITIES

        gd0 = np.full(101, self.reference.shear_rate)
        phi = np.linspace(0.0, 1.0, 101)
        p = np.full(101, c.p0)
        f = SEGREGATION_VELOCITIES[cl.segregation_velocity](gd0, phi, p, prm)[0]
        D = DIFFUSIVITIES[cl.diffusivity](gd0, phi, p, prm)[0]
        return float(np.max(f / D) * self.grid.dz)


@jit
def _face_stencil(y, k_in, k, u_top):
    """``(du [m s-1], gammadot [s-1], phi_f [1], dphi/dz [m-1])`` at face k of y.

    Face k has cell k - 1 below and cell k above. At a wall the velocity jump ``du`` is
    taken across the half cell to the wall velocity (0 at the bottom, ``u_top`` [1] at
    the top) and phi is the adjacent cell's, with zero gradient (the walls carry no
    species flux). The spacing is inverted once (``1/dz``), so the face loops multiply.
    """
    N = y.size // 2
    inv_dz = 1.0 / k_in.dz
    if k == 0:
        jump, inv_spacing, pf, dp = y[0], 2.0 * inv_dz, y[1], 0.0
    elif k == N:
        jump, inv_spacing, pf, dp = u_top - y[2 * N - 2], 2.0 * inv_dz, y[2 * N - 1], 0.0
    else:
        jump, inv_spacing = y[2 * k] - y[2 * k - 2], inv_dz
        pf, dp = 0.5 * (y[2 * k + 1] + y[2 * k - 1]), (y[2 * k + 1] - y[2 * k - 1]) * inv_dz
    du = jump * k_in.u0
    return du, du * inv_spacing, pf, dp


@jit
def _top_velocity(y, k_in):
    """The top wall's velocity ``uh(h)`` [1]: 1 for a prescribed velocity, else the top cell's."""
    return 1.0 if k_in.velocity_top else y[y.size - 2]


@jit
def _face_stress(k_in, k, g, pf):
    """The stress at face k for the shear rate ``g`` [s-1] and ``phi_f = pf`` [1].

    ``tau = mubar(I_e) p I / I_e`` [Pa] with ``I_e = sqrt(I^2 + I_reg^2)`` (the
    start-from-rest regularisation, :data:`STRESS_I_REG`), from the compiled laws of
    :mod:`segen.laws.rheology` and :mod:`segen.laws.segregation`. Returns
    ``(tau, dbar, I, I_e, sign(g), mu(I_e), I / I_e)``, the last six for the
    derivatives of :func:`_face_kernel`.
    """
    i_reg = k_in.i_reg
    dbar = mean_diameter_law(pf, k_in.d_large, k_in.size_ratio)
    I = inertial_number_law(g, dbar, k_in.sqrt_rho_p[k])
    ie = math.sqrt(I * I + i_reg * i_reg)
    sgn = 1.0 if g > 0.0 else (-1.0 if g < 0.0 else 0.0)
    mu = friction_scalar(ie, k_in.friction)
    odd = sgn * I / ie if ie > 0.0 else sgn
    tau = bidisperse_friction_law(mu, pf, k_in.chi_mu) * k_in.pressure[k] * odd
    return tau, dbar, I, ie, sgn, mu, odd


@jit
def _face_closures(k_in, k, g, pf):
    """``(f, df/dgd, df/dphi, D, dD/dgd, dD/dphi)`` of the run's closure laws at face k.

    ``f`` [m s-1] and ``D`` [m2 s-1] at the shear rate ``g`` [s-1], ``phi_f = pf`` and
    the face pressure (:func:`segen.laws.segregation.evaluate_velocity`,
    :func:`segen.laws.segregation.evaluate_diffusivity`).
    """
    p = k_in.pressure[k]
    fv, df_dg, df_dp = evaluate_velocity(k_in.velocity_code, g, pf, p, k_in.velocity_constants)
    Dv, dD_dg, dD_dp = evaluate_diffusivity(k_in.diffusivity_code, g, pf, p,
                                            k_in.diffusivity_constants)
    return fv, df_dg, df_dp, Dv, dD_dg, dD_dp


@jit
def _face_kernel(y, k_in, derivatives):
    """Face stresses, fluxes and (optionally) their derivatives, one loop over faces.

    ``y`` is the interleaved state, ``k_in`` the :class:`KernelInputs` of the model.
    Returns ``(faces, slopes)``: a :class:`FaceQuantities` and a
    :class:`FaceDerivatives` (empty arrays unless ``derivatives``).
    Each face is :func:`_face_stencil`, :func:`_face_stress` and :func:`_face_closures`,
    as in :func:`_stress_flux_kernel`. At a stress top ``tau_N = mu0 p0`` and the shear
    rate there is undefined (NaN). Fluxes are positive upward:
    ``J = -f phi (1 - phi) - D dphi/dz``.
    """
    N = y.size // 2
    p, sqrt_rho_p, chi = k_in.pressure, k_in.sqrt_rho_p, k_in.chi_mu
    i_reg = k_in.i_reg
    dd = mean_diameter_slope(k_in.d_large, k_in.size_ratio)
    M = N + 1
    gd, phif, dphi, inert = np.empty(M), np.empty(M), np.zeros(M), np.empty(M)
    tau, du, f, D = np.empty(M), np.empty(M), np.empty(M), np.empty(M)
    seg, dif = np.zeros(M), np.zeros(M)
    nd = M if derivatives else 0
    dtau_dgd, dtau_dphi = np.zeros(nd), np.zeros(nd)
    dJ_dgd, dJ_dphi = np.zeros(nd), np.zeros(nd)
    u_top = _top_velocity(y, k_in)
    for k in range(M):
        du[k], g, pf, dp = _face_stencil(y, k_in, k, u_top)
        phif[k] = pf
        dphi[k] = dp
        if k == N and not k_in.velocity_top:
            gd[k] = math.nan
            inert[k] = math.nan
            tau[k] = k_in.stress_top
            f[k] = math.nan
            D[k] = math.nan
            continue
        gd[k] = g
        tau[k], dbar, I, ie, sgn, mu, odd = _face_stress(k_in, k, g, pf)
        inert[k] = I
        fv, df_dg, df_dp, Dv, dD_dg, dD_dp = _face_closures(k_in, k, g, pf)
        f[k] = fv
        D[k] = Dv
        wall = k == 0 or k == N
        mix = pf * (1.0 - pf)
        if not wall:
            seg[k] = -fv * mix
            dif[k] = -Dv * dp
        if derivatives:
            dmu = friction_derivative_scalar(ie, k_in.friction)
            # d/dI [mu(I_e) I / I_e] = mu'(I_e) (I/I_e)^2 + mu(I_e) I_reg^2 / I_e^3
            if ie > 0.0:
                dg_dI = dmu * (I / ie) ** 2 + mu * i_reg * i_reg / ie**3
            else:
                dg_dI = dmu
            if not math.isfinite(dg_dI):
                dg_dI = 0.0
            pref = bidisperse_friction_law(1.0, pf, chi)  # mubar / mu
            dtau_dgd[k] = pref * p[k] * dg_dI * inertial_number_law(1.0, dbar, sqrt_rho_p[k])
            dI_dphi = inertial_number_law(g, dd, sqrt_rho_p[k])
            dtau_dphi[k] = p[k] * (
                bidisperse_friction_slope(mu, chi) * odd + pref * sgn * dg_dI * dI_dphi
            )
            if not wall:
                dJ_dgd[k] = -(df_dg * mix + dD_dg * dp)
                dJ_dphi[k] = -(df_dp * mix + fv * (1.0 - 2.0 * pf) + dD_dp * dp)
    faces = FaceQuantities(gd, phif, dphi, p, inert, tau, du, f, D, seg, dif)
    return faces, FaceDerivatives(dtau_dgd, dtau_dphi, dJ_dgd, dJ_dphi)


@jit
def _stress_flux_kernel(y, k_in, tau, du, seg, dif):
    """Only ``tau``, ``du`` and the two upward fluxes at all faces, into given arrays.

    What the right-hand side and the energetics need, by the same face functions as
    :func:`_face_kernel` (so the results agree to the last bit), without its other
    arrays: these are evaluated five or six times per step, and allocating and filling
    the face kernel's dozen arrays is a fifth of their cost.
    """
    N = y.size // 2
    u_top = _top_velocity(y, k_in)
    for k in range(N + 1):
        du[k], g, pf, dp = _face_stencil(y, k_in, k, u_top)
        seg[k] = 0.0
        dif[k] = 0.0
        if k == N and not k_in.velocity_top:
            tau[k] = k_in.stress_top
            continue
        tau[k] = _face_stress(k_in, k, g, pf)[0]
        if k != 0 and k != N:
            fv, _, _, Dv, _, _ = _face_closures(k_in, k, g, pf)
            seg[k] = -fv * (pf * (1.0 - pf))
            dif[k] = -Dv * dp


@jit
def _rhs_kernel(y, k_in):
    """The right-hand side: the divergence of the face stress and flux."""
    N = y.size // 2
    dy = np.empty(2 * N)
    _rhs_into(y, k_in, np.empty(N + 1), np.empty(N + 1), np.empty(N + 1), np.empty(N + 1), dy)
    return dy


@jit
def _rhs_into(y, k_in, tau, du, seg, dif, dy):
    """:func:`_rhs_kernel` into ``dy``, with the face arrays (N + 1 each) as work space.

    The compiled run loop (:mod:`segen.cell.stepper`) calls this at every Newton iteration
    with the same arrays instead of allocating five new ones.
    """
    N = y.size // 2
    _stress_flux_kernel(y, k_in, tau, du, seg, dif)
    a_u, a_phi, dz = k_in.a_u, k_in.a_phi, k_in.dz
    cu = a_u / dz
    cphi = -a_phi / dz
    for j in range(N):
        dy[2 * j] = cu * (tau[j + 1] - tau[j])
        dy[2 * j + 1] = cphi * ((seg[j + 1] + dif[j + 1]) - (seg[j] + dif[j]))


@jit
def _jacobian_kernel(y, k_in):
    """Banded Jacobian (3 sub-, 3 super-diagonals), a new (7, 2N) array (:func:`_jacobian_into`)."""
    ab = np.empty((7, y.size))
    _jacobian_into(y, k_in, ab)
    return ab


@jit
def _jacobian_into(y, k_in, ab):
    """Banded Jacobian (3 sub-, 3 super-diagonals) from the face derivatives, into ``ab``.

    Face k lies between cell k - 1 (L, below) and cell k (R, above). For each face the
    stress and flux depend on (uh, phi) of L and R through the shear rate
    ``gd = u0 (uh_R - uh_L) / spacing`` and ``phi_f``, ``dphi/dz``. Row j of the
    Jacobian is ``a_u [dtau_{j+1} - dtau_j] / dz`` for uh and
    ``-a_phi [dJ_{j+1} - dJ_j] / dz`` for phi. Wall faces have one neighbour; the
    wall fluxes are zero. ``ab`` (7, 2N) is overwritten: the compiled run loop passes its
    own Jacobian array, so no array is allocated and copied per evaluation.
    """
    faces, slopes = _face_kernel(y, k_in, True)
    D = faces.diffusivity
    dtau_dgd, dtau_dphi = slopes.stress_shear_rate, slopes.stress_phi
    dJ_dgd, dJ_dphi = slopes.flux_shear_rate, slopes.flux_phi
    N = y.size // 2
    u0, dz = k_in.u0, k_in.dz
    au, ap = k_in.a_u / dz, -k_in.a_phi / dz
    up = 3
    ab[:, :] = 0.0
    for k in range(N + 1):
        spacing = 0.5 * dz if (k == 0 or k == N) else dz
        g_u = u0 / spacing
        # d(face quantity)/d(unknown) for the L (k-1) and R (k) cells
        if k == 0:
            wL, wR = 0.0, 1.0
        elif k == N:
            wL, wR = 1.0, 0.0
        else:
            wL, wR = 0.5, 0.5
        t_uR = dtau_dgd[k] * g_u if k < N else 0.0
        t_uL = -dtau_dgd[k] * g_u if k > 0 else 0.0
        t_pL, t_pR = dtau_dphi[k] * wL, dtau_dphi[k] * wR
        wall = k == 0 or k == N
        # J = -f phi (1 - phi) - D dphi/dz with dphi/dz = (phi_R - phi_L) / dz
        J_uR = 0.0 if wall else dJ_dgd[k] * g_u
        J_uL = -J_uR
        J_pL = 0.0 if wall else dJ_dphi[k] * 0.5 + D[k] / dz
        J_pR = 0.0 if wall else dJ_dphi[k] * 0.5 - D[k] / dz
        # face k enters row k - 1 (cell below) with +, row k (cell above) with -
        for cell, sign in ((k - 1, 1.0), (k, -1.0)):
            if cell < 0 or cell >= N:
                continue
            ru, rp = 2 * cell, 2 * cell + 1
            for col_cell, tu, tp, fu, fp in ((k - 1, t_uL, t_pL, J_uL, J_pL),
                                             (k, t_uR, t_pR, J_uR, J_pR)):
                if col_cell < 0 or col_cell >= N:
                    continue
                cu, cp = 2 * col_cell, 2 * col_cell + 1
                ab[up + ru - cu, cu] += sign * au * tu
                ab[up + ru - cp, cp] += sign * au * tp
                ab[up + rp - cu, cu] += sign * ap * fu
                ab[up + rp - cp, cp] += sign * ap * fp
