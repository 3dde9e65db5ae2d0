"""segen: energetics of particle-size segregation in sheared bidisperse granular flows.

Implements Trewhela & Ulloa, "Energetics of particle-size segregation": a continuum
segregation-diffusion model coupled to the partially regularised mu(I) rheology in a
plate-driven shear cell, its gravitational-potential and kinetic-energy budgets and
the dimensionless numbers that organise them. ``../shared/spec/MODEL.md`` of the
project states the physics contract.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("segen")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
