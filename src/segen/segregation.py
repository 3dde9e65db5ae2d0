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
from numpy.typing import ArrayLike, NDArray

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


def _velocity_trewhela(
    gd: FloatArray, phi: FloatArray, p: FloatArray, prm: Parameters
) -> tuple[FloatArray, FloatArray, FloatArray]:
    m, cl = prm.material, prm.closures
    a = m.size_ratio - 1.0
    d = mean_diameter(phi, m.d_large, m.size_ratio)
    dd = -m.d_large * (1.0 - 1.0 / m.size_ratio)  # d dbar / d phi
    k = cl.cB * m.grain_density * m.gravity / p
    S = a + cl.cE * (1.0 - phi) * a * a
    f = k * np.abs(gd) * d * d * S
    df_dgd = k * np.sign(gd) * d * d * S
    df_dphi = k * np.abs(gd) * (2.0 * d * dd * S - d * d * cl.cE * a * a)
    return f, df_dgd, df_dphi


def _velocity_constant(
    gd: FloatArray, phi: FloatArray, p: FloatArray, prm: Parameters
) -> tuple[FloatArray, FloatArray, FloatArray]:
    m, cl = prm.material, prm.closures
    gd0, d0, p0 = reference_state(prm)
    a = m.size_ratio - 1.0
    k = cl.cB * m.grain_density * m.gravity * gd0 * d0 * d0 / p0
    f = k * (a + cl.cE * (1.0 - phi) * a * a)
    return f, np.zeros_like(f), np.full_like(f, -k * cl.cE * a * a)


def _diffusivity_utter(
    gd: FloatArray, phi: FloatArray, p: FloatArray, prm: Parameters
) -> tuple[FloatArray, FloatArray, FloatArray]:
    m, cl = prm.material, prm.closures
    d = mean_diameter(phi, m.d_large, m.size_ratio)
    dd = -m.d_large * (1.0 - 1.0 / m.size_ratio)
    D = cl.cA * np.abs(gd) * d * d
    return D, cl.cA * np.sign(gd) * d * d, cl.cA * np.abs(gd) * 2.0 * d * dd


def _diffusivity_constant(
    gd: FloatArray, phi: FloatArray, p: FloatArray, prm: Parameters
) -> tuple[FloatArray, FloatArray, FloatArray]:
    gd0, d0, _ = reference_state(prm)
    D = np.full(np.shape(phi), prm.closures.cA * gd0 * d0 * d0)
    return D, np.zeros_like(D), np.zeros_like(D)


#: Segregation-velocity laws by name: ``law(gd, phi, p, prm) -> (f, df/dgd, df/dphi)``.
SEGREGATION_VELOCITIES: dict[str, ClosureLaw] = {
    "trewhela2021": _velocity_trewhela,
    "constant": _velocity_constant,
}

#: Diffusivity laws by name: ``law(gd, phi, p, prm) -> (D, dD/dgd, dD/dphi)``.
DIFFUSIVITIES: dict[str, ClosureLaw] = {
    "utter_behringer2004": _diffusivity_utter,
    "constant": _diffusivity_constant,
}
