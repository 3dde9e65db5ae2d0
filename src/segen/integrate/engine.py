"""The compiled banded BDF engine: a whole integration in one compiled loop.

:func:`integrate_banded` integrates ``dy/dt = f(y)`` for a system whose Jacobian is
banded (``kl`` sub- and ``ku`` super-diagonals) with scipy's BDF algorithm
(``scipy.integrate.BDF``: variable order 1-5, quasi-constant step size, the NDF
modification of Shampine & Reichelt 1997, Newton iterations with a frozen Jacobian),
step for step, with the Newton matrix ``I - c J`` in band storage and factorised by
the compiled banded LU of :mod:`segen.integrate.banded`. The step loop itself is
compiled. The integrands (a model's budget terms) are integrated by the same BDF
formula, as quadrature components outside the error test, one evaluation a step
(:func:`_quadrature_step`; as CVODES integrates quadratures), so that the integral of
the rate of an energy linear in the state equals its change up to the Newton
iteration's residual. After each step the loop records what
:mod:`segen.integrate.protocol` defines (outputs, sign changes, the steady test).
Python is touched at the start, at a sign change to locate, at the end, and (with a
progress callback or a wall-clock limit) once per output time, never once per step.

The problem is given by a :class:`BandedProblem`: its compiled callbacks, by name, in
a :class:`Callbacks` record, and an opaque model-argument record ``args`` (a named
tuple) that the engine passes to every callback unchanged. The engine knows no physics.

The run loop's state is named: a :data:`STATE` record (times, step size, order,
tolerances, band widths), a :data:`COUNTERS` record (the cost: ``nfev``, ``njev``,
``nlu``, steps, rejected steps), a :data:`WATCH` record (the sign change watched), a
:class:`Workspace` of the arrays carried between steps, a :class:`Scratch` of a
step's arrays and an :class:`Outputs` record of what is recorded. The records are
numpy structured arrays of one element (fields by name in compiled code and in
Python, cached by numba like any array).

Compiled callbacks and numba's cache: the engine's functions call a model's
callbacks through :func:`rhs_into`, :func:`jacobian_into` and :func:`integrands_into`,
which numba resolves at compile time, by the class of the argument record, to the
callbacks registered for it (:func:`register_callbacks`; :func:`integrate_banded`
registers ``problem.callbacks``): direct calls, specialised and inlined as any call of
one compiled function by another, with no dispatcher passed as a value (a function
whose arguments hold a dispatcher cannot be loaded from numba's cache: its type names
the function object). The engine compiled for a model's record is therefore cached
like every other compiled function of segen.

References
----------
Shampine & Reichelt (1997), SIAM J. Sci. Comput. 18, 1.
Byrne & Hindmarsh (1975), ACM Trans. Math. Softw. 1, 71.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numba.extending import overload
from numpy.typing import NDArray

from segen.core.jit import jit
from segen.integrate.banded import band_factor_into, band_solve_into, lu_width
from segen.integrate.protocol import (
    Integration,
    SignChange,
    SolverError,
    SteadyCriterion,
    locate_sign_change,
    new_checkpoints,
    sign_change_candidate,
    steady_test,
)

__all__ = ["BandedProblem", "Callbacks", "Outputs", "Scratch", "Workspace", "integrate_banded",
           "run_loop", "register_callbacks", "rhs_into", "jacobian_into", "integrands_into",
           "STATE", "COUNTERS", "WATCH", "change_D", "TOO_SMALL_STEP"]

FloatArray = NDArray[np.float64]

MAX_ORDER = 5
NEWTON_MAXITER = 4
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
_KAPPA = np.array([0.0, -0.1850, -1.0 / 9.0, -0.0823, -0.0415, 0.0])
_GAMMA = np.hstack((0.0, np.cumsum(1.0 / np.arange(1, MAX_ORDER + 1))))
_ALPHA = (1.0 - _KAPPA) * _GAMMA
_ERROR_CONST = _KAPPA * _GAMMA + 1.0 / np.arange(1, MAX_ORDER + 2)

TOO_SMALL_STEP = "Required step size is less than spacing between numbers."

#: The run loop's state, one record: times [unit of t], step size, tolerances, the band
#: widths, the BDF order, the steps taken at this size, whether the LU factors of
#: ``I - c J`` are current, whether t reached ``t_bound``, and the next output index.
STATE = np.dtype([
    ("t", np.float64), ("t_old", np.float64), ("h_abs", np.float64),
    ("t_bound", np.float64), ("rtol", np.float64), ("atol", np.float64),
    ("newton_tol", np.float64), ("kl", np.int64), ("ku", np.int64), ("order", np.int64),
    ("n_equal_steps", np.int64), ("lu_valid", np.bool_), ("finished", np.bool_),
    ("k_out", np.int64),
], align=True)
#: The cost of the integration: right-hand sides, Jacobians, LU factorisations,
#: accepted steps, rejected step attempts and rescalings of the difference arrays (one
#: count for the state's and the quadrature's together).
COUNTERS = np.dtype([("nfev", np.int64), ("njev", np.int64), ("nlu", np.int64),
                     ("n_steps", np.int64), ("n_rejected", np.int64),
                     ("n_rescales", np.int64)], align=True)
#: The sign change watched: the integrand's index, the direction (-1, 0, +1), the start
#: of the watched interval [unit of t] and whether it is still watched.
WATCH = np.dtype([("component", np.int64), ("direction", np.float64),
                  ("t_min", np.float64), ("active", np.bool_)], align=True)

# Return codes of run_loop.
OUTPUT, STEADY, FINISHED, FAILED, CROSSING = range(5)


class Callbacks(NamedTuple):
    """The model's compiled functions the engine calls, by name.

    Each is a compiled function (``segen.core.jit.jit``) taking the state ``y`` (n,),
    the model's argument record ``args`` (passed through unchanged) and an output
    array it overwrites:

    * ``rhs_into(y, args, out)``: ``dy/dt`` into ``out`` (n,);
    * ``jacobian_into(y, args, J)``: the Jacobian in band storage into ``J``
      (kl + ku + 1, n), ``J[ku + i - j, j] = dF_i/dy_j``;
    * ``integrands_into(y, args, out)``: the m integrands into ``out`` (m,), integrated
      in time, recorded at the outputs, and watched for sign changes.
    """

    rhs_into: Any
    jacobian_into: Any
    integrands_into: Any


class BandedProblem(NamedTuple):
    """An autonomous system for :func:`integrate_banded`.

    Attributes
    ----------
    callbacks : Callbacks
        The compiled right-hand side, Jacobian and integrands.
    args : typing.NamedTuple
        The model's argument record, passed to every callback unchanged (its
        constants, arrays and work space); its class is what the compiled engine finds
        the callbacks by (:func:`register_callbacks`), so one class has one set.
    bandwidth : (int, int)
        Numbers of sub- and super-diagonals ``(kl, ku)`` of the Jacobian.
    n_integrands : int
        Number m of integrands.
    """

    callbacks: Callbacks
    args: Any
    bandwidth: tuple[int, int]
    n_integrands: int


class Workspace(NamedTuple):
    """The arrays that carry the integration from one call of :func:`run_loop` to the next.

    ``D`` (MAX_ORDER + 3, n): the difference array; ``J`` (kl + ku + 1, n): the banded
    Jacobian; ``LU`` (n, 2 kl + ku + 2) and ``piv`` (n,): the factors of ``I - c J``;
    ``y``, ``y_old``: the state after and before the last step; ``nodes`` (2, m): the
    integrands at the previous step end and at the last one; ``Dq`` (MAX_ORDER + 3, 2 m)
    and ``dq`` (2 m,): the difference array of the integrals of the integrands and of
    their absolute values (integrals first; ``Dq[0]`` holds them at ``t``) and its last
    correction.
    """

    D: FloatArray
    J: FloatArray
    LU: FloatArray
    piv: NDArray[np.int64]
    y: FloatArray
    y_old: FloatArray
    nodes: FloatArray
    Dq: FloatArray
    dq: FloatArray


class Scratch(NamedTuple):
    """The scratch arrays (n,) of a step, allocated by :func:`run_loop` once per call.

    The new state, the accumulated Newton correction, the prediction, ``psi``, the
    error scale, the Newton increment, the right-hand side and ``1 / scale``. Allocated
    in compiled code, as rows of one array, as the compiled run loop always allocated
    them (no allocation in a step).
    """

    y_new: FloatArray
    d: FloatArray
    y_predict: FloatArray
    psi: FloatArray
    scale: FloatArray
    dy: FloatArray
    f: FloatArray
    inv_scale: FloatArray


class Outputs(NamedTuple):
    """The requested output times (k,) and what is recorded at them.

    ``y`` (k, n) the states, ``integrals``/``abs_integrals`` (k, m) the integrals of the
    integrands and of their absolute values from t = 0, ``integrands`` (k, m) their
    values.
    """

    times: FloatArray
    y: FloatArray
    integrals: FloatArray
    abs_integrals: FloatArray
    integrands: FloatArray


# --- the callbacks, found by the type of the model's argument record ----------------------

#: The :class:`Callbacks` of each model, by the class of its argument record.
_CALLBACKS: dict[type, Callbacks] = {}


def register_callbacks(args_class: type, callbacks: Callbacks) -> None:
    """Declare the callbacks of the models whose argument record is an ``args_class``.

    ``args_class`` is a ``typing.NamedTuple`` class (numba compiles its instances as
    named tuples), defined in an importable module (not a script or a test file):
    numba caches the engine compiled for it under the class's name, and every process
    that loads the engine's cache imports the classes named there
    (:mod:`segen.integrate.examples` shows a problem outside the cell). Registering
    another set for a class already registered is an error: the engine compiled for it
    would keep the first.
    """
    known = _CALLBACKS.get(args_class)
    if known is not None and known != callbacks:
        raise ValueError(f"{args_class.__name__} already has other callbacks: {known}")
    _CALLBACKS[args_class] = callbacks


def _callbacks_of(args: Any) -> Callbacks:
    """The registered callbacks of an argument record's numba type."""
    cls = getattr(args, "instance_class", None)
    if cls not in _CALLBACKS:
        raise TypeError(f"no callbacks registered for the argument record {args}: give it "
                        "as BandedProblem.args (a typing.NamedTuple)")
    return _CALLBACKS[cls]


def rhs_into(y: FloatArray, args: Any, out: FloatArray) -> None:
    """The model's ``Callbacks.rhs_into`` for ``args`` (compiled: resolved at compile time)."""
    _CALLBACKS[type(args)].rhs_into(y, args, out)


def jacobian_into(y: FloatArray, args: Any, J: FloatArray) -> None:
    """The model's ``Callbacks.jacobian_into`` for ``args``."""
    _CALLBACKS[type(args)].jacobian_into(y, args, J)


def integrands_into(y: FloatArray, args: Any, out: FloatArray) -> None:
    """The model's ``Callbacks.integrands_into`` for ``args``."""
    _CALLBACKS[type(args)].integrands_into(y, args, out)


@overload(rhs_into)
def _rhs_into_compiled(y, args, out):
    f = _callbacks_of(args).rhs_into

    def call(y, args, out):
        f(y, args, out)

    return call


@overload(jacobian_into)
def _jacobian_into_compiled(y, args, J):
    f = _callbacks_of(args).jacobian_into

    def call(y, args, J):
        f(y, args, J)

    return call


@overload(integrands_into)
def _integrands_into_compiled(y, args, out):
    f = _callbacks_of(args).integrands_into

    def call(y, args, out):
        f(y, args, out)

    return call


# --- the bookkeeping of a step (as scipy's BDF, element by element) --------------------


@jit
def _rms(x: FloatArray, scale: FloatArray) -> float:
    s = 0.0
    for i in range(x.size):
        v = x[i] / scale[i]
        s += v * v
    return float(np.sqrt(s / x.size))


@jit
def _predict_into(D: FloatArray, order: int, gamma: FloatArray, alpha: FloatArray,
                  atol: float, rtol: float, y: FloatArray, psi: FloatArray,
                  scale: FloatArray) -> None:
    """:func:`_predict` into given arrays (the compiled run loop reuses them every step).

    Element by element the same operations in the same order as the array expressions
    it replaced, so the predictions agree to the last bit.
    """
    n = D.shape[1]
    for i in range(n):
        y[i] = 0.0
        psi[i] = 0.0
    for k in range(order + 1):
        for i in range(n):
            y[i] += D[k, i]
    for k in range(1, order + 1):
        g = gamma[k]
        for i in range(n):
            psi[i] += g * D[k, i]
    a = alpha[order]
    for i in range(n):
        psi[i] /= a
        scale[i] = atol + rtol * np.abs(y[i])


@jit
def _compute_R(order: int, factor: float) -> FloatArray:
    M = np.zeros((order + 1, order + 1))
    M[0, :] = 1.0
    for i in range(1, order + 1):
        for j in range(1, order + 1):
            M[i, j] = (i - 1 - factor * j) / i
    for i in range(1, order + 1):  # cumulative product down the columns
        for j in range(order + 1):
            M[i, j] *= M[i - 1, j]
    return M


@jit
def change_D(D: FloatArray, order: int, factor: float) -> None:
    """Rescale the difference array in place for a step-size change by ``factor``.

    ``D[:order+1] = (R(factor) U)^T D[:order+1]`` as scipy's ``change_D``; the small
    products are written as loops (a BLAS call here would wake BLAS's threads, which
    then spin on the other core).
    """
    R = _compute_R(order, factor)
    U = _compute_R(order, 1.0)
    k = order + 1
    RU = np.zeros((k, k))
    for i in range(k):
        for j in range(k):
            s = 0.0
            for m in range(k):
                s += R[i, m] * U[m, j]
            RU[i, j] = s
    n = D.shape[1]
    new = np.zeros((k, n))
    for j in range(k):  # new[j] = sum_i RU[i, j] D[i]
        for i in range(k):
            w = RU[i, j]
            if w != 0.0:
                for c in range(n):
                    new[j, c] += w * D[i, c]
    D[:k] = new


@jit
def _update_D(D: FloatArray, d: FloatArray, order: int) -> None:
    """scipy's update of the difference array after a step with correction ``d``.

    ``D[order + 2] = d - D[order + 1]``, ``D[order + 1] = d``, then
    ``D[i] += D[i + 1]`` for i = order .. 0: element by element, the same operations
    without a temporary row.
    """
    n = D.shape[1]
    for c in range(n):
        D[order + 2, c] = d[c] - D[order + 1, c]
        D[order + 1, c] = d[c]
    for i in range(order, -1, -1):
        for c in range(n):
            D[i, c] += D[i + 1, c]


@jit
def _rescale(ws, order, factor, cnt):
    """Rescale both difference arrays (state ``ws.D``, quadrature ``ws.Dq``) by ``factor``.

    Every change of step size or order goes through here, so ``cnt.n_rescales`` counts
    them (the cost of a run's rescaling, in ``make bench``'s floor).
    """
    change_D(ws.D, order, factor)
    change_D(ws.Dq, order, factor)
    cnt.n_rescales += 1


@jit
def _order_norms(D: FloatArray, order: int, error_const: FloatArray,
                 scale: FloatArray) -> tuple[float, float]:
    m = _rms(error_const[order - 1] * D[order], scale) if order > 1 else np.inf
    p = _rms(error_const[order + 1] * D[order + 2], scale) if order < MAX_ORDER else np.inf
    return m, p


@jit
def _dense(D: FloatArray, t_now: float, h: float, order: int, t: float) -> FloatArray:
    y = np.empty(D.shape[1])
    _dense_into(D, t_now, h, order, t, y)
    return y


@jit
def _dense_into(D: FloatArray, t_now: float, h: float, order: int, t: float,
                y: FloatArray) -> None:
    """:func:`_dense` into ``y`` (same operations, element by element, no temporaries)."""
    n = D.shape[1]
    for i in range(n):
        y[i] = D[0, i]
    prod = 1.0
    for k in range(order):
        prod *= (t - (t_now - h * k)) / (h * (1 + k))
        for i in range(n):
            y[i] += prod * D[k + 1, i]


# --- the step -----------------------------------------------------------------------------


@jit
def _newton(args, s, c, ws, sc, cnt):
    """Newton iterations of one BDF step (scipy's ``solve_bdf_system``, compiled).

    The iterate and the accumulated correction are written into ``sc.y_new`` and
    ``sc.d``; returns ``(converged, iterations)``.
    """
    y, d, dy, f, inv_scale = sc.y_new, sc.d, sc.dy, sc.f, sc.inv_scale
    y_predict, psi, scale = sc.y_predict, sc.psi, sc.scale
    n = y_predict.size
    y[:] = y_predict
    d[:] = 0.0
    for i in range(n):
        inv_scale[i] = 1.0 / scale[i]
    dy_norm_old = -1.0
    converged = False
    k = 0
    tol = s.newton_tol
    kl, ku = s.kl, s.ku
    for k in range(NEWTON_MAXITER):
        rhs_into(y, args, f)
        cnt.nfev += 1
        finite = True
        for i in range(n):
            v = f[i]
            if not np.isfinite(v):
                finite = False
                break
            dy[i] = c * v - psi[i] - d[i]
        if not finite:
            break
        band_solve_into(ws.LU, ws.piv, dy, kl, ku)
        # The norm of the increment and the update in one pass. scipy updates only
        # after the divergence test below; an iterate that fails it is never used
        # (the step is retried from its prediction: y and d are set anew above), so
        # updating first changes nothing.
        sq = 0.0
        for i in range(n):
            v = dy[i] * inv_scale[i]
            sq += v * v
            y[i] += dy[i]
            d[i] += dy[i]
        dy_norm = np.sqrt(sq / n)
        rate = dy_norm / dy_norm_old if dy_norm_old > 0 else -1.0
        if rate >= 0:
            if rate >= 1 or rate ** (NEWTON_MAXITER - k) / (1 - rate) * dy_norm > tol:
                break
        if dy_norm == 0 or (rate >= 0 and rate / (1 - rate) * dy_norm < tol):
            converged = True
            break
        dy_norm_old = dy_norm
    return converged, k + 1


@jit
def _bdf_step(args, s, cnt, ws, sc):
    """One accepted step of scipy's ``BDF._step_impl`` (compiled). False on failure.

    ``s`` (:data:`STATE`), ``cnt`` (:data:`COUNTERS`) and the arrays of ``ws``
    (:class:`Workspace`) and ``sc`` (:class:`Scratch`) are updated in place.
    """
    D, y = ws.D, ws.y
    t = s.t
    min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
    h_abs = s.h_abs
    order = s.order
    if h_abs < min_step:
        _rescale(ws, order, min_step / h_abs, cnt)
        h_abs = min_step
        s.n_equal_steps = 0
    current_jac = False
    rtol, atol, t_bound = s.rtol, s.atol, s.t_bound
    y_new, d, scale = sc.y_new, sc.d, sc.scale
    while True:
        if h_abs < min_step:
            return False
        t_new = t + h_abs
        if t_new > t_bound:
            t_new = t_bound
            _rescale(ws, order, (t_new - t) / h_abs, cnt)
            s.n_equal_steps = 0
            s.lu_valid = False
        h_abs = t_new - t
        _predict_into(D, order, _GAMMA, _ALPHA, atol, rtol, sc.y_predict, sc.psi, scale)
        c = h_abs / _ALPHA[order]
        converged = False
        n_iter = 0
        while not converged:
            if not s.lu_valid:
                band_factor_into(ws.J, c, s.kl, s.ku, ws.LU, ws.piv)
                cnt.nlu += 1
                s.lu_valid = True
            converged, n_iter = _newton(args, s, c, ws, sc, cnt)
            if not converged:
                if current_jac:
                    break
                jacobian_into(sc.y_predict, args, ws.J)
                cnt.njev += 1
                s.lu_valid = False
                current_jac = True
        if not converged:
            h_abs *= 0.5
            _rescale(ws, order, 0.5, cnt)
            s.n_equal_steps = 0
            s.lu_valid = False
            cnt.n_rejected += 1
            continue
        safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + n_iter)
        ec = _ERROR_CONST[order]
        sq = 0.0
        for i in range(y.size):  # _rms(ec * d, scale) without the temporary
            scale[i] = atol + rtol * np.abs(y_new[i])
            e = ec * d[i] / scale[i]
            sq += e * e
        error_norm = np.sqrt(sq / y.size)
        if error_norm > 1:
            factor = max(MIN_FACTOR, safety * error_norm ** (-1.0 / (order + 1)))
            h_abs *= factor
            _rescale(ws, order, factor, cnt)
            s.n_equal_steps = 0
            cnt.n_rejected += 1
            # as scipy: Newton converged, so the old factors are kept (a stale c)
        else:
            break
    s.n_equal_steps += 1
    cnt.n_steps += 1
    s.t_old, s.t, s.h_abs = t, t_new, h_abs
    y[:] = y_new
    _update_D(D, d, order)
    _quadrature_step(args, ws, y, order, c)
    if t_new >= t_bound:
        s.finished = True
    if s.n_equal_steps < order + 1:
        return True
    error_m, error_p = _order_norms(D, order, _ERROR_CONST, scale)
    best, best_k = -1.0, 0
    for k in range(3):
        norm = (error_m, error_norm, error_p)[k]
        fk = np.inf if norm == 0.0 else norm ** (-1.0 / (order + k))
        if fk > best:  # first maximum, as np.argmax
            best, best_k = fk, k
    new_order = order + best_k - 1
    factor = min(MAX_FACTOR, safety * best)
    s.order = new_order
    s.h_abs = h_abs * factor
    _rescale(ws, new_order, factor, cnt)
    s.n_equal_steps = 0
    s.lu_valid = False
    return True


# --- what a step records (segen.integrate.protocol) ----------------------------------------


@jit
def _quadrature_step(args, ws, y, order, c):
    """The integrals over an accepted step, by the step's own BDF formula.

    The integrands r(y) (and their absolute values) are integrated as quadrature
    components of the system, ``dq/dt = r(y)``, outside the error test and the Newton
    iteration (as CVODES integrates quadratures): the same prediction from their
    difference array ``ws.Dq``, the same ``c = h / alpha`` and ``psi``, and a correction
    that is exact in one evaluation, since r does not depend on q:
    ``q_new = q_pred + d``, ``d = c r(y_new) - psi``. Applied to an integrand that is the
    rate of a linear functional of the state, ``r = w . f(y)``, it gives
    ``w . (y_new - y_old)`` up to the Newton iteration's residual: a budget of an energy
    linear in the state closes to that residual, not to a quadrature error. ``ws.Dq`` is
    rescaled with ``ws.D`` at every change of step size and order (:func:`change_D`).
    The integrands at ``y`` (the new state) are written into ``ws.nodes[1]``.
    """
    Dq, dq, r = ws.Dq, ws.dq, ws.nodes[1]
    integrands_into(y, args, r)
    m = r.size
    a = _ALPHA[order]
    for i in range(2 * m):
        psi = 0.0
        for k in range(1, order + 1):
            psi += _GAMMA[k] * Dq[k, i]
        v = r[i] if i < m else abs(r[i - m])
        dq[i] = c * v - psi / a
    _update_D(Dq, dq, order)


@jit
def _outputs(args, s, ws, out):
    """Record every output time in (t_old, t] (state, integrands, integrals).

    The state and the integrals at an output time are the dense outputs of their
    difference arrays (``ws.D``, ``ws.Dq``); the integrands are evaluated there.
    """
    t_new = s.t
    k = s.k_out
    m = ws.Dq.shape[1] // 2
    while k < out.times.size and out.times[k] <= t_new:
        tk = out.times[k]
        q = np.empty(2 * m)
        _dense_into(ws.D, s.t, s.h_abs, s.order, tk, out.y[k])
        integrands_into(out.y[k], args, out.integrands[k])
        _dense_into(ws.Dq, s.t, s.h_abs, s.order, tk, q)
        for i in range(m):
            out.integrals[k, i] = q[i]
            out.abs_integrals[k, i] = q[m + i]
        k += 1
    s.k_out = k


@jit
def run_loop(args, state, counters, ws, out, watch, steady, checkpoints,
             return_at_outputs):
    """Step until an output (if asked), a sign change, steady state, the end or a failure.

    Parameters
    ----------
    args : record
        The model's arguments, passed to its callbacks (:func:`register_callbacks`).
    state, counters, watch : ndarray
        One-element records of :data:`STATE`, :data:`COUNTERS`, :data:`WATCH`.
    ws : Workspace
        The step's arrays.
    out : Outputs
        The output times and the recorded values.
    steady, checkpoints : ndarray
        :meth:`segen.integrate.protocol.SteadyCriterion.as_array` (``steady[0] = inf``
        for no test) and its checkpoints.
    return_at_outputs : bool
        Return after each step that wrote an output.

    Returns
    -------
    int
        :data:`OUTPUT`, :data:`STEADY`, :data:`FINISHED`, :data:`FAILED` or
        :data:`CROSSING` (a sign change candidate, to be located by the caller).
    """
    s, cnt, w = state[0], counters[0], watch[0]
    v = np.empty((8, ws.y.size))
    sc = Scratch(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7])
    while True:
        ws.y_old[:] = ws.y
        ws.nodes[0] = ws.nodes[1]
        if not _bdf_step(args, s, cnt, ws, sc):
            return FAILED
        k_before = s.k_out
        _outputs(args, s, ws, out)
        if w.active:
            comp = w.component
            if sign_change_candidate(ws.nodes[0, comp], ws.nodes[1, comp], s.t,
                                     w.t_min, w.direction):
                return CROSSING
        if s.finished:
            return FINISHED
        if steady_test(s.t, s.t_old, ws.y, ws.y_old, steady, checkpoints):
            return STEADY
        if return_at_outputs and s.k_out > k_before:
            return OUTPUT


# --- the Python side ------------------------------------------------------------------------


def _first_step(rhs: Callable[[FloatArray], FloatArray], y: FloatArray, f0: FloatArray,
                interval: float, rtol: float, atol: float) -> float:
    """The first step of scipy's ``select_initial_step`` for order 1 (Hairer et al. II.4)."""
    scale = atol + np.abs(y) * rtol
    d0 = _rms(y, scale)
    d1 = _rms(f0, scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    f1 = rhs(y + h0 * f0)
    d2 = _rms(f1 - f0, scale) / h0
    h1 = max(1e-6, h0 * 1e-3) if (d1 <= 1e-15 and d2 <= 1e-15) else \
        (0.01 / max(d1, d2)) ** 0.5
    return float(min(100 * h0, h1, interval))


def _locate(integrands: Callable[[FloatArray], FloatArray], sign_change: SignChange,
            state: NDArray[Any], ws: Workspace) -> float | None:
    """The sign change of the last step on its dense output, or None (not confirmed)."""
    comp = int(sign_change.component)  # type: ignore[arg-type]
    s = state[0]
    Dc = ws.D.copy()
    t_now, h_now, order = float(s["t"]), float(s["h_abs"]), int(s["order"])

    def g(tt: float) -> float:
        return float(integrands(_dense(Dc, t_now, h_now, order, tt))[comp])

    return locate_sign_change(g, float(ws.nodes[-1, comp]), float(s["t_old"]), t_now,
                              sign_change.t_min)


def integrate_banded(
    problem: BandedProblem,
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
    first_step: float | None = None,
) -> Integration:
    """Integrate ``problem`` from ``t = 0`` until steady or ``t_max``, compiled.

    Parameters
    ----------
    problem : BandedProblem
        The system: its compiled callbacks, arguments and band widths.
    y0 : ndarray
        Initial state, shape (n,).
    t_max : float
        Time limit [unit of t].
    output_times : ndarray
        Times at which the state, the integrands and their integrals are recorded;
        ``0`` and the final time are always recorded.
    rtol, atol : float
        Tolerances of the BDF steps (as for ``scipy.integrate.BDF``) [1], [unit of y].
    steady : SteadyCriterion, optional
        Stop test, evaluated after every step.
    sign_change : SignChange, optional
        A sign change of one integrand (``component`` must be set) to locate.
    max_wall_time : float, optional
        Wall-clock limit [s], checked at output times.
    progress : callable, optional
        Called with t at every output time and at the end.
    first_step : float, optional
        Initial step; by default chosen as scipy does.

    Returns
    -------
    Integration
        With ``rates`` (the integrands at the recorded times), ``n_rejected`` and
        ``n_rescales``.

    Raises
    ------
    SolverError
        If a step falls below the spacing of floating-point numbers.
    ValueError
        If ``sign_change`` has no ``component`` or ``t_max`` is not positive.
    """
    start = _time.perf_counter()
    if not t_max > 0.0:
        raise ValueError("integrate_banded integrates forward: t_max must be positive")
    if sign_change is not None and sign_change.component is None:
        raise ValueError("integrate_banded watches integrands: SignChange.component is needed")
    args = problem.args
    register_callbacks(type(args), problem.callbacks)
    kl, ku = int(problem.bandwidth[0]), int(problem.bandwidth[1])
    m = int(problem.n_integrands)
    y = np.array(y0, dtype=np.float64)
    n = y.size

    def rhs(yy: FloatArray) -> FloatArray:
        f = np.empty(n)
        rhs_into(yy, args, f)
        return f

    def integrands(yy: FloatArray) -> FloatArray:
        r = np.empty(m)
        integrands_into(yy, args, r)
        return r

    state = np.zeros(1, STATE)
    counters = np.zeros(1, COUNTERS)
    s, cnt = state[0], counters[0]
    f0 = rhs(y)
    cnt["nfev"] = 1
    if first_step is None:
        h_abs = _first_step(rhs, y, f0, float(t_max), rtol, atol)
        cnt["nfev"] += 1
    else:
        h_abs = float(first_step)
    s["h_abs"], s["t_bound"], s["rtol"], s["atol"] = h_abs, float(t_max), rtol, atol
    s["newton_tol"] = max(10 * np.finfo(float).eps / rtol, min(0.03, rtol**0.5))
    s["kl"], s["ku"], s["order"] = kl, ku, 1
    D = np.zeros((MAX_ORDER + 3, n))
    D[0] = y
    D[1] = f0 * h_abs
    J = np.zeros((kl + ku + 1, n))
    jacobian_into(y, args, J)
    cnt["njev"] = 1
    r0 = integrands(y)
    nodes = np.zeros((2, m))
    nodes[1] = r0

    Dq = np.zeros((MAX_ORDER + 3, 2 * m))
    Dq[1, :m] = r0 * h_abs
    Dq[1, m:] = np.abs(r0) * h_abs
    ws = Workspace(D=D, J=J, LU=np.zeros((n, lu_width(kl, ku))),
                   piv=np.zeros(n, dtype=np.int64), y=y, y_old=y.copy(), nodes=nodes,
                   Dq=Dq, dq=np.zeros(2 * m))
    out_t = np.sort(np.asarray(output_times, float))
    out_t = out_t[(out_t > 0.0) & (out_t < t_max)]
    n_out = out_t.size
    # Row 0 holds t = 0 and one spare row the end state, so that the result is a view
    # of these arrays (a run's states are a few hundred kB: copying them costs time).
    y_all, rate_all = np.zeros((n_out + 2, n)), np.zeros((n_out + 2, m))
    int_all, abs_all = np.zeros((n_out + 2, m)), np.zeros((n_out + 2, m))
    y_all[0], rate_all[0] = y, r0
    out = Outputs(times=out_t, y=y_all[1:], integrals=int_all[1:],
                  abs_integrals=abs_all[1:], integrands=rate_all[1:])
    watch = np.zeros(1, WATCH)
    if sign_change is not None:
        w = watch[0]
        w["component"] = int(sign_change.component)  # type: ignore[arg-type]
        w["direction"] = sign_change.direction
        w["t_min"], w["active"] = sign_change.t_min, True
    sp = np.zeros(7) if steady is None else steady.as_array()
    if steady is None:
        sp[0] = np.inf
    chk = new_checkpoints()
    crossings: list[float] = []
    return_at_outputs = progress is not None or max_wall_time is not None
    loop_args = (args, state, counters, ws, out, watch, sp, chk, return_at_outputs)
    while True:
        code = run_loop(*loop_args)
        if code == FAILED:
            raise SolverError(
                f"BandedBDF failed at t = {s['t']:.6g} ({TOO_SMALL_STEP}); try a "
                "smaller rtol/atol, more cells, or another method (Radau, LSODA)",
                t_reached=float(s["t"]), reason=TOO_SMALL_STEP)
        if code == CROSSING:
            assert sign_change is not None
            t_cross = _locate(integrands, sign_change, state, ws)
            if t_cross is not None:
                crossings.append(t_cross)
                if sign_change.first_only:
                    watch[0]["active"] = False
            if s["finished"]:
                code = FINISHED
            elif steady_test(s["t"], s["t_old"], ws.y, ws.y_old, sp, chk):
                # the stop test of this step was not yet evaluated
                code = STEADY
            else:
                continue
        if code == OUTPUT:
            if progress is not None:
                progress(float(s["t"]))
            if max_wall_time is not None and _time.perf_counter() - start > max_wall_time:
                status = "wall_time"
                break
            continue
        status = "steady" if code == STEADY else "t_max"
        break
    if progress is not None:
        progress(float(s["t"]))
    t_end = float(s["t"])
    k_out = int(s["k_out"])
    ts = np.concatenate([[0.0], out_t[:k_out]])
    rows = k_out + 1
    if ts[-1] < t_end:  # the end state, into the spare row
        ts = np.append(ts, t_end)
        y_all[rows], int_all[rows], abs_all[rows] = y, Dq[0, :m], Dq[0, m:]
        rate_all[rows] = nodes[-1]
        rows += 1
    return Integration(
        t=ts, y=y_all[:rows], integrals=int_all[:rows], abs_integrals=abs_all[:rows],
        status=status, nfev=int(cnt["nfev"]), njev=int(cnt["njev"]), nlu=int(cnt["nlu"]),
        n_steps=int(cnt["n_steps"]), wall_time=_time.perf_counter() - start,
        method="BandedBDF", rtol=rtol, atol=atol,
        crossings={} if sign_change is None else {sign_change.name: crossings},
        rates=rate_all[:rows], n_rejected=int(cnt["n_rejected"]),
        n_rescales=int(cnt["n_rescales"]),
    )
