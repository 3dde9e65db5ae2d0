"""segen: energetics of particle-size segregation in sheared bidisperse granular flows.

Implements Trewhela & Ulloa, "Energetics of particle-size segregation": a continuum
segregation-diffusion model coupled to the partially regularised mu(I) rheology in a
plate-driven shear cell, its gravitational-potential and kinetic-energy budgets and
the dimensionless numbers that organise them. ``docs/model.md`` records the equations
segen solves and the decisions taken where the paper is silent.

The public face, exported lazily (PEP 562) so that ``import segen`` stays cheap:

* :func:`paper_parameters` -- the paper's parameters (:class:`Parameters`);
* :func:`simulate` -- one shear-cell run to steady state, an ``xarray.Dataset``;
* :func:`steady_state` -- the semi-analytic steady state (an independent check);
* :func:`save`, :func:`open` -- a run to and from netCDF; :func:`summary_of` its summary;
* ``budget`` -- the budgets of a flow field read from a file (where installed);
* :class:`InputError` -- the error raised for bad input.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any


def _version() -> str:
    """The installed version; importlib.metadata costs ~0.05 s, so only on first use."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("segen")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0.0.0+unknown"

#: Public name -> (module, attribute). Nothing is imported until a name is used.
_EXPORTS: dict[str, tuple[str, str]] = {
    "paper_parameters": ("segen.laws.parameters", "paper_parameters"),
    "Parameters": ("segen.laws.parameters", "Parameters"),
    "simulate": ("segen.cell.simulation", "simulate"),
    "simulate_many": ("segen.study.batch", "simulate_many"),
    "steady_state": ("segen.cell.steady", "steady_state"),
    "save": ("segen.core.io", "save"),
    "open": ("segen.core.io", "load"),
    "summary_of": ("segen.core.io", "summary_of"),
    "budget": ("segen.energy.field_budget", "budget"),
    "InputError": ("segen.core.errors", "InputError"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562)."""
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    try:
        module, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'segen' has no attribute {name!r}") from None
    try:
        value = getattr(import_module(module), attribute)
    except (ImportError, AttributeError) as e:  # an optional part that is not installed
        raise AttributeError(f"segen.{name} is not available: {e}") from None
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS) | {"__version__"})
