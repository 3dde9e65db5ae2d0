"""Segregation and diffusion closures for a bidisperse mixture.

Plain vectorised functions named after the quantity and its source, plus two
registries (plain dicts) from which a model picks a law by name. A registry entry
``law(shear_rate, phi, pressure, parameters)`` returns the coefficient and its
partial derivatives with respect to the shear rate and to phi, which the model's
analytic Jacobian needs.

References
----------
Trewhela, Ancey & Gray (2021), J. Fluid Mech. 916, A55 (segregation velocity).
Utter & Behringer (2004), Phys. Rev. E 69, 031308 (shear-induced diffusivity).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .errors import InputError
from .parameters import Parameters

__all__ = [
    "mean_diameter",
    "segregation_function",
    "segregation_velocity_trewhela2021",
    "diffusivity_utter_behringer2004",
    "reference_state",
    "SEGREGATION_VELOCITIES",
    "DIFFUSIVITIES",
]

FloatArray = NDArray[np.float64]
#: (shear_rate [s-1], phi [1], pressure [Pa], parameters) -> (value, d/dshear_rate, d/dphi)
ClosureLaw = Callable[
    [FloatArray, FloatArray, FloatArray, Parameters], tuple[FloatArray, FloatArray, FloatArray]
]


def mean_diameter(phi: ArrayLike, d_large: float, size_ratio: float) -> FloatArray:
    """Concentration-averaged diameter ``dbar = phi d_s + (1 - phi) d_l`` [m].

    Parameters
    ----------
    phi : array_like
        Small-grain concentration [1].
    d_large : float
        Large-grain diameter d_l [m].
    size_ratio : float
        R = d_l / d_s [1].

    Notes
    -----
    Equivalently ``dbar = (1 - chi_d phi) R d_s`` with ``chi_d = (R - 1)/R`` (paper sec. 2).
    """
    return d_large * (1.0 - (1.0 - 1.0 / size_ratio) * np.asarray(phi, dtype=float))


def segregation_function(phi: ArrayLike, size_ratio: float, cE: float) -> FloatArray:
    """Size-ratio and asymmetry factor ``S(phi) = (R - 1) + cE (1 - phi) (R - 1)^2`` [1].

    Parameters
    ----------
    phi : array_like
        Small-grain concentration [1].
    size_ratio : float
        R = d_l / d_s [1].
    cE : float
        Asymmetry constant E of Trewhela et al. (2021) [1].
    """
    a = size_ratio - 1.0
    return a + cE * (1.0 - np.asarray(phi, dtype=float)) * a * a


def segregation_velocity_trewhela2021(
    shear_rate: ArrayLike,
    dbar: ArrayLike,
    pressure: ArrayLike,
    phi: ArrayLike,
    *,
    size_ratio: float,
    cB: float,
    cE: float,
    grain_density: float,
    gravity: float,
) -> FloatArray:
    """Segregation velocity ``f = (cB rho g |gammadot| dbar^2 / p) S(phi)`` [m s-1].

    Positive: small grains move down (against z), large grains up.

    Parameters
    ----------
    shear_rate : array_like
        du/dz [s-1]; only its magnitude enters.
    dbar : array_like
        Local mean diameter [m].
    pressure : array_like
        Pressure [Pa].
    phi : array_like
        Small-grain concentration [1].
    size_ratio, cB, cE : float
        R [1] and the constants B, E [1] of Trewhela et al. (2021).
    grain_density : float
        rho_* [kg m-3].
    gravity : float
        g [m s-2].

    Notes
    -----
    Paper eq. ``fsl``; vanishes at R = 1.

    References
    ----------
    Trewhela, Ancey & Gray (2021), J. Fluid Mech. 916, A55.
    """
    d = np.asarray(dbar, dtype=float)
    return (
        cB * grain_density * gravity * np.abs(shear_rate) * d * d / np.asarray(pressure)
        * segregation_function(phi, size_ratio, cE)
    )


def diffusivity_utter_behringer2004(
    shear_rate: ArrayLike, dbar: ArrayLike, *, cA: float
) -> FloatArray:
    """Shear-induced diffusivity ``D = cA |gammadot| dbar^2`` [m2 s-1].

    Parameters
    ----------
    shear_rate : array_like
        du/dz [s-1].
    dbar : array_like
        Local mean diameter [m].
    cA : float
        Constant A [1] (0.108 in the paper).

    References
    ----------
    Utter & Behringer (2004), Phys. Rev. E 69, 031308.
    """
    d = np.asarray(dbar, dtype=float)
    return cA * np.abs(shear_rate) * d * d


def reference_state(parameters: Parameters) -> tuple[float, float, float]:
    """Reference shear rate u0/h [s-1], diameter dbar(phibar) [m] and pressure p0 [Pa].

    These define the constant-coefficient closures and the dimensionless numbers
    (MODEL.md section 6).
    """
    m, c = parameters.material, parameters.cell
    gd0 = c.u0 / parameters.depth
    d0 = float(mean_diameter(c.phi_mean, m.d_large, m.size_ratio))
    return gd0, d0, c.p0


# --- registry entries: value and partial derivatives --------------------------------
#
# Each law is one scalar, compiled function ``law(gd, phi, p, c) -> (value, d/dgd,
# d/dphi)`` with its constants in the array ``c``. The model's face kernel calls it
# per face (by code); the registry functions below apply it to arrays. One formula,
# one place.

@njit(cache=True)
def law_trewhela2021(
    gd: float, phi: float, p: float, c: FloatArray
) -> tuple[float, float, float]:
    """Segregation velocity of eq. ``fsl`` and its partials; ``c = [d_l, R, cB, cE, rho, g]``."""
    d_l, R, cB, cE, rho, g = c[0], c[1], c[2], c[3], c[4], c[5]
    a = R - 1.0
    d = d_l * (1.0 - (1.0 - 1.0 / R) * phi)
    dd = -d_l * (1.0 - 1.0 / R)  # d dbar / d phi
    k = cB * rho * g / p
    S = a + cE * (1.0 - phi) * a * a
    agd = abs(gd)
    sgd = 1.0 if gd > 0.0 else (-1.0 if gd < 0.0 else 0.0)
    return (k * agd * d * d * S, k * sgd * d * d * S,
            k * agd * (2.0 * d * dd * S - d * d * cE * a * a))


@njit(cache=True)
def law_velocity_constant(
    gd: float, phi: float, p: float, c: FloatArray
) -> tuple[float, float, float]:
    """Constant-coefficient segregation velocity ``k S(phi)``; ``c = [k, R - 1, cE]``."""
    k, a, cE = c[0], c[1], c[2]
    return k * (a + cE * (1.0 - phi) * a * a), 0.0, -k * cE * a * a


@njit(cache=True)
def law_utter_behringer2004(
    gd: float, phi: float, p: float, c: FloatArray
) -> tuple[float, float, float]:
    """Diffusivity ``cA |gd| dbar^2`` and its partials; ``c = [d_l, R, cA]``."""
    d_l, R, cA = c[0], c[1], c[2]
    d = d_l * (1.0 - (1.0 - 1.0 / R) * phi)
    dd = -d_l * (1.0 - 1.0 / R)
    sgd = 1.0 if gd > 0.0 else (-1.0 if gd < 0.0 else 0.0)
    return cA * abs(gd) * d * d, cA * sgd * d * d, cA * abs(gd) * 2.0 * d * dd


@njit(cache=True)
def law_diffusivity_constant(
    gd: float, phi: float, p: float, c: FloatArray
) -> tuple[float, float, float]:
    """Constant diffusivity ``D0``; ``c = [D0]``."""
    return c[0], 0.0, 0.0


@njit(cache=True)
def evaluate_law(kind: int, code: int, gd: float, phi: float, p: float,
                 c: FloatArray) -> tuple[float, float, float]:
    """Dispatch to a law by (kind, code): kind 0 = velocity, 1 = diffusivity."""
    if kind == 0:
        if code == 0:
            return law_trewhela2021(gd, phi, p, c)
        return law_velocity_constant(gd, phi, p, c)
    if code == 0:
        return law_utter_behringer2004(gd, phi, p, c)
    return law_diffusivity_constant(gd, phi, p, c)


@njit(cache=True)
def _apply(kind: int, code: int, gd: FloatArray, phi: FloatArray, p: FloatArray,
           c: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = gd.size
    v, dg, dp = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        v[i], dg[i], dp[i] = evaluate_law(kind, code, gd[i], phi[i], p[i], c)
    return v, dg, dp


def law_constants(kind: str, name: str, parameters: Parameters) -> tuple[int, FloatArray]:
    """The code and constant array of a law, for :func:`evaluate_law`.

    Parameters
    ----------
    kind : {"velocity", "diffusivity"}
    name : str
        A key of :data:`SEGREGATION_VELOCITIES` or :data:`DIFFUSIVITIES`.
    parameters : Parameters
        The run.
    """
    m, cl = parameters.material, parameters.closures
    if kind == "velocity":
        if name == "trewhela2021":
            return 0, np.array([m.d_large, m.size_ratio, cl.cB, cl.cE, m.grain_density, m.gravity])
        if name == "constant":
            gd0, d0, p0 = reference_state(parameters)
            k = cl.cB * m.grain_density * m.gravity * gd0 * d0 * d0 / p0
            return 1, np.array([k, m.size_ratio - 1.0, cl.cE])
    elif kind == "diffusivity":
        if name == "utter_behringer2004":
            return 0, np.array([m.d_large, m.size_ratio, cl.cA])
        if name == "constant":
            gd0, d0, _ = reference_state(parameters)
            return 1, np.array([cl.cA * gd0 * d0 * d0])
    raise InputError(f"unknown {kind} law {name!r}")


def _registry_entry(kind: str, name: str) -> ClosureLaw:
    k = 0 if kind == "velocity" else 1

    def law(gd: FloatArray, phi: FloatArray, p: FloatArray,
            prm: Parameters) -> tuple[FloatArray, FloatArray, FloatArray]:
        code, c = law_constants(kind, name, prm)
        g, ph, pp = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (gd, phi, p)))
        out = _apply(k, code, g.ravel(), ph.ravel(), pp.ravel(), c)
        return out[0].reshape(g.shape), out[1].reshape(g.shape), out[2].reshape(g.shape)

    law.__name__ = f"{kind}_{name}"
    law.__doc__ = f"{kind} law {name!r} on arrays: (value, d/dshear_rate, d/dphi)."
    return law


#: Segregation-velocity laws by name: ``law(gd, phi, p, prm) -> (f, df/dgd, df/dphi)``.
SEGREGATION_VELOCITIES: dict[str, ClosureLaw] = {
    n: _registry_entry("velocity", n) for n in ("trewhela2021", "constant")
}

#: Diffusivity laws by name: ``law(gd, phi, p, prm) -> (D, dD/dgd, dD/dphi)``.
DIFFUSIVITIES: dict[str, ClosureLaw] = {
    n: _registry_entry("diffusivity", n) for n in ("utter_behringer2004", "constant")
}
