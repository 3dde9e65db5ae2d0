"""The shear cell as a problem of the compiled BDF engine: its callbacks and its record.

:func:`run_shear_cell` integrates a :class:`segen.cell.model.ShearCell` with
:func:`segen.integrate.engine.integrate_banded`. This module is what the cell gives the
engine: the compiled callbacks (right-hand side and banded Jacobian of
:mod:`segen.cell.model`, the budget terms of :mod:`segen.cell.energetics` as the
integrands), the record :class:`CellArguments` they receive (the model's kernel
inputs, the energetics constants and the work space of the face arrays, passed through
the engine unchanged).
The steps, the quadrature, the outputs, the sign change and the steady test are the
engine's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from segen.cell.energetics import RATES, _rate_kernel_into
from segen.cell.model import ShearCell, _jacobian_into, _rhs_into
from segen.core.jit import jit
from segen.integrate.engine import BandedProblem, Callbacks, integrate_banded
from segen.integrate.protocol import Integration, SignChange, SteadyCriterion
from segen.laws.numbers import froude, stress_number

__all__ = ["run_shear_cell", "cell_problem", "CellArguments", "rate_arguments"]

FloatArray = NDArray[np.float64]


class CellArguments(NamedTuple):
    """What the cell's callbacks receive through the engine.

    Attributes
    ----------
    kernel_inputs : KernelInputs
        :attr:`segen.cell.model.ShearCell.kernel_inputs`, as the model's kernels take it.
    rates : (float, float, float)
        ``(Fr^2, Pi, p0)`` of the energetics kernel (:func:`rate_arguments`).
    work : ndarray, shape (4, N + 1)
        Work space of the face arrays (stress, velocity jump, segregation and
        diffusion fluxes), reused by every call.
    """

    kernel_inputs: Any
    rates: tuple[float, float, float]
    work: FloatArray


# --- the callbacks (segen.integrate.engine.Callbacks) -----------------------------------


@jit
def _rhs_cb(y, args, out):
    """``dy/dth`` into ``out`` (:func:`segen.cell.model._rhs_into`)."""
    w = args.work
    _rhs_into(y, args.kernel_inputs, w[0], w[1], w[2], w[3], out)


@jit
def _jacobian_cb(y, args, J):
    """The banded Jacobian (3, 3) into ``J`` (:func:`segen.cell.model._jacobian_into`)."""
    _jacobian_into(y, args.kernel_inputs, J)


@jit
def _rates_cb(y, args, out):
    """The budget terms (:data:`segen.cell.energetics.RATES`, in order) into ``out``."""
    w = args.work
    r = args.rates
    terms = _rate_kernel_into(y, args.kernel_inputs, r[0], r[1], r[2], w[0], w[1], w[2],
                              w[3])
    for i in range(len(terms)):
        out[i] = terms[i]


# --- the Python side ---------------------------------------------------------------------


def rate_arguments(model: ShearCell) -> tuple[float, float, float]:
    """The extra arguments of the energetics kernel: ``(Fr^2, Pi, p0)``."""
    prm = model.parameters
    return (froude(prm) ** 2, stress_number(prm), prm.cell.p0)


def cell_problem(model: ShearCell) -> BandedProblem:
    """The shear cell as a :class:`segen.integrate.engine.BandedProblem`."""
    args = CellArguments(model.kernel_inputs, rate_arguments(model),
                         np.empty((4, model.n_cells + 1)))
    return BandedProblem(callbacks=Callbacks(_rhs_cb, _jacobian_cb, _rates_cb), args=args,
                         bandwidth=model.bandwidth, n_integrands=len(RATES))


def run_shear_cell(
    model: ShearCell,
    y0: FloatArray,
    *,
    t_max: float,
    output_times: FloatArray,
    rtol: float,
    atol: float,
    steady: SteadyCriterion | None = None,
    sign_change: SignChange | None = None,
    max_wall_time: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> Integration:
    """Integrate the shear cell from ``th = 0`` until steady or ``t_max``, compiled.

    Parameters
    ----------
    model : ShearCell
        The discretised shear cell (its kernels are called from compiled code).
    y0 : ndarray
        Initial interleaved state.
    t_max : float
        Time limit [th].
    output_times : ndarray
        Times at which the state, the budget terms and their integrals are recorded
        [th]; ``0`` and the final time are always recorded.
    rtol, atol : float
        Tolerances of the BDF steps (as for ``scipy.integrate.BDF``) [1].
    steady : SteadyCriterion, optional
        Stop test, evaluated after every step.
    sign_change : SignChange, optional
        A sign change of one budget term (``component`` must be set) to locate.
    max_wall_time : float, optional
        Wall-clock limit [s], checked at output times.
    progress : callable, optional
        Called with th at every output time.

    Returns
    -------
    Integration
        As :func:`segen.integrate.engine.integrate_banded`, with ``rates`` (the budget
        terms of :data:`segen.cell.energetics.RATES` at the recorded times).

    Raises
    ------
    SolverError
        If a step falls below the spacing of floating-point numbers.
    """
    if sign_change is not None and sign_change.component is None:
        raise ValueError("run_shear_cell watches budget terms: SignChange.component is needed")
    return integrate_banded(cell_problem(model), y0, t_max=t_max, output_times=output_times,
                            rtol=rtol, atol=atol, steady=steady, sign_change=sign_change,
                            max_wall_time=max_wall_time, progress=progress)
