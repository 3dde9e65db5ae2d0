"""Integrate a method-of-lines system in time. Knows the protocol, not the physics.

:func:`integrate` steps one of scipy's stiff integrators (BDF, Radau, LSODA) by hand
so that it can, between steps,

* write the state at prescribed output times from the step's dense output,
* accumulate time integrals of user integrands by Gauss-Legendre quadrature of the
  dense output (budget residuals without extra ODE unknowns, which would break the
  banded Jacobian),
* locate sign changes of user functions by root finding on the dense output,
* stop when a user steady-state test passes, or at a time or wall-clock limit.

It returns an :class:`Integration` that carries its cost (``nfev``, ``njev``,
``nlu``, steps) like ``scipy.integrate.solve_ivp``.
"""

from __future__ import annotations

import logging
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import BDF, LSODA, Radau
from scipy.optimize import brentq

from .bdf import BandedBDF
from .errors import InputError

__all__ = ["integrate", "Integration", "SignChange", "SolverError", "METHODS"]

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
METHODS: dict[str, Any] = {"BandedBDF": BandedBDF, "BDF": BDF, "Radau": Radau, "LSODA": LSODA}

# Step quadrature: 4-point Gauss-Lobatto on [0, 1] (exact to degree 5, the highest
# order of BDF's dense output). Its end points are the step's end states, so each
# step costs two new integrand evaluations.
_LOB_X = np.array([0.5 - 0.5 / np.sqrt(5.0), 0.5 + 0.5 / np.sqrt(5.0)])
_LOB_W_END, _LOB_W_IN = 1.0 / 12.0, 5.0 / 12.0
# Partial steps (up to an output time): 3-point Gauss-Legendre on [0, 1].
_GL_X, _GL_W = np.polynomial.legendre.leggauss(3)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


class SolverError(RuntimeError):
    """The integrator failed; the message names the time reached, the reason and a remedy."""

    def __init__(self, message: str, t_reached: float = float("nan"), reason: str = "") -> None:
        super().__init__(message)
        self.t_reached = t_reached
        self.reason = reason

    def __reduce__(self) -> tuple[type, tuple[str, float, str]]:
        # picklable, so that a failure in a worker process arrives intact
        return (SolverError, (str(self), self.t_reached, self.reason))


@dataclass(frozen=True)
class SignChange:
    """Watch ``g(t, y)`` for a sign change after ``t_min``.

    ``direction`` -1 records crossings from positive to negative, +1 the reverse,
    0 both. The first crossing (or all, with ``first_only=False``) is located by
    root finding on the dense output. With ``component = k`` the step-end values are
    taken from the integrand's k-th entry (already computed) instead of calling g.
    """

    name: str
    g: Callable[[float, FloatArray], float]
    direction: int = 0
    t_min: float = 0.0
    first_only: bool = True
    component: int | None = None


@dataclass
class Integration:
    """Result of :func:`integrate`.

    Attributes
    ----------
    t : output times, increasing, ending at the final time.
    y : states at ``t``, shape (len(t), n).
    integrals : cumulative time integrals of the integrands at ``t``, shape (len(t), m).
    abs_integrals : cumulative integrals of their absolute values.
    status : ``"steady"``, ``"t_max"`` or ``"wall_time"``.
    crossings : located sign changes, name -> list of times.
    """

    t: FloatArray
    y: FloatArray
    integrals: FloatArray
    abs_integrals: FloatArray
    status: str
    nfev: int
    njev: int
    nlu: int
    n_steps: int
    wall_time: float
    method: str
    rtol: float
    atol: float
    crossings: dict[str, list[float]] = field(default_factory=dict)

    @property
    def steady(self) -> bool:
        return self.status == "steady"


def integrate(
    fun: Callable[[float, FloatArray], FloatArray],
    y0: FloatArray,
    *,
    t_max: float,
    output_times: Sequence[float] | FloatArray = (),
    method: str = "BDF",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    jac: Callable[[float, FloatArray], Any] | None = None,
    jac_banded: Callable[[float, FloatArray], FloatArray] | None = None,
    bandwidth: tuple[int, int] | None = None,
    first_step: float | None = None,
    steady: Callable[[float, FloatArray, FloatArray], bool] | None = None,
    integrand: Callable[[float, FloatArray], FloatArray] | None = None,
    sign_changes: Sequence[SignChange] = (),
    max_wall_time: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> Integration:
    """Integrate ``dy/dt = fun(t, y)`` from ``t = 0`` until steady or ``t_max``.

    Parameters
    ----------
    fun : callable
        Right-hand side.
    y0 : ndarray
        Initial state at t = 0.
    t_max : float
        Time limit.
    output_times : sequence of float
        Times at which the state is recorded (beyond the stop are dropped); ``t = 0``
        and the final time are always recorded.
    method : {"BDF", "Radau", "LSODA", "BandedBDF"}
        scipy integrator, or :class:`segen.bdf.BandedBDF` (needs ``jac_banded``).
    rtol, atol : float
        Tolerances passed to the integrator.
    jac : callable, optional
        Sparse (or dense) Jacobian, for BDF and Radau.
    jac_banded : callable, optional
        Jacobian in LAPACK banded storage with ``bandwidth = (lower, upper)``, for LSODA
        and BandedBDF.
    first_step : float, optional
        Initial step.
    steady : callable, optional
        ``steady(t, y, rate) -> bool`` evaluated after each step, ``rate`` being the
        mean rate of the step ``(y - y_old) / (t - t_old)`` (no extra evaluation, and
        an upper bound of the end rate for a decaying mode); True stops the run.
    integrand : callable, optional
        ``integrand(t, y) -> array (m,)``; its time integral is accumulated.
    sign_changes : sequence of SignChange
        Functions whose sign changes are located.
    max_wall_time : float, optional
        Wall-clock limit [s].
    progress : callable, optional
        Called with the current time after each step.

    Raises
    ------
    SolverError
        If the integrator fails.
    """
    if method not in METHODS:
        raise InputError(f"method {method!r} is not one of {', '.join(METHODS)}")
    y0 = np.asarray(y0, dtype=float)
    opts: dict[str, Any] = dict(rtol=rtol, atol=atol)
    if first_step is not None:
        opts["first_step"] = first_step
    if method == "LSODA":
        if jac_banded is not None and bandwidth is not None:
            opts.update(jac=jac_banded, lband=bandwidth[0], uband=bandwidth[1])
    elif method == "BandedBDF":
        opts.update(jac=jac_banded, bandwidth=bandwidth)
    elif jac is not None:
        opts["jac"] = jac
    solver = METHODS[method](fun, 0.0, y0, t_max, **opts)

    out_t = np.asarray(sorted(t for t in output_times if 0.0 < t < t_max), dtype=float)
    ts: list[float] = [0.0]
    ys: list[FloatArray] = [y0.copy()]
    f_end = None if integrand is None else np.atleast_1d(integrand(0.0, y0))
    m = 0 if f_end is None else f_end.size
    acc = np.zeros(m)
    acc_abs = np.zeros(m)
    ints: list[FloatArray] = [acc.copy()]
    ints_abs: list[FloatArray] = [acc_abs.copy()]
    crossings: dict[str, list[float]] = {s.name: [] for s in sign_changes}
    g_prev = {
        s.name: (s.g(0.0, y0) if s.component is None else f_end[s.component])  # type: ignore[index]
        for s in sign_changes
    }
    k_out = 0
    n_steps = 0
    status = "t_max"
    start = _time.perf_counter()

    def quad(dense: Any, a: float, b: float) -> tuple[FloatArray, FloatArray]:
        """Gauss-Legendre over part of a step, [a, b]."""
        if m == 0 or b <= a:
            return np.zeros(m), np.zeros(m)
        assert integrand is not None
        vals = np.array([integrand(a + (b - a) * x, dense(a + (b - a) * x)) for x in _GL_X])
        return (b - a) * (_GL_W @ vals), (b - a) * (_GL_W @ np.abs(vals))

    y_old = y0.copy()
    while True:
        message = solver.step()
        if solver.status == "failed":
            raise SolverError(
                f"{method} failed at t = {solver.t:.6g} ({message}); try a smaller rtol/atol, "
                "more cells, or another method (Radau, LSODA)",
                t_reached=float(solver.t),
                reason=str(message),
            )
        n_steps += 1
        t_old, t_new = float(solver.t_old), float(solver.t)
        dense = solver.dense_output() if (m or len(out_t) or sign_changes) else None
        # outputs inside (t_old, t_new]
        while k_out < len(out_t) and out_t[k_out] <= t_new:
            assert dense is not None
            tk = float(out_t[k_out])
            q, qa = quad(dense, t_old, tk)
            ts.append(tk)
            ys.append(np.asarray(dense(tk)))
            ints.append(acc + q)
            ints_abs.append(acc_abs + qa)
            k_out += 1
        if m:
            assert integrand is not None and f_end is not None and dense is not None
            hstep = t_new - t_old
            f_in = [integrand(t_old + hstep * x, dense(t_old + hstep * x)) for x in _LOB_X]
            f_new = np.atleast_1d(integrand(t_new, solver.y))
            acc = acc + hstep * (_LOB_W_END * (f_end + f_new) + _LOB_W_IN * (f_in[0] + f_in[1]))
            acc_abs = acc_abs + hstep * (
                _LOB_W_END * (np.abs(f_end) + np.abs(f_new))
                + _LOB_W_IN * (np.abs(f_in[0]) + np.abs(f_in[1]))
            )
            f_end = f_new
        for s in sign_changes:
            if s.first_only and crossings[s.name]:
                continue
            g_new = s.g(t_new, solver.y) if s.component is None else f_end[s.component]  # type: ignore[index]
            g_old = g_prev[s.name]
            g_prev[s.name] = g_new
            if t_new <= s.t_min or not (np.sign(g_old) * np.sign(g_new) < 0):
                continue
            if s.direction and np.sign(g_new - g_old) != np.sign(s.direction):
                continue
            assert dense is not None
            a = max(t_old, s.t_min)
            if np.sign(s.g(a, dense(a))) == np.sign(g_new):
                continue
            crossings[s.name].append(
                float(brentq(lambda tt, s=s, d=dense: s.g(tt, d(tt)), a, t_new, xtol=1e-12 * t_new))
            )
        if progress is not None:
            progress(t_new)
        if solver.status == "finished":
            status = "t_max"
            break
        if steady is not None and steady(t_new, solver.y, (solver.y - y_old) / (t_new - t_old)):
            status = "steady"
            break
        y_old = solver.y.copy()
        if max_wall_time is not None and _time.perf_counter() - start > max_wall_time:
            status = "wall_time"
            log.warning("wall-time limit %.1f s reached at t = %.6g", max_wall_time, t_new)
            break
    wall = _time.perf_counter() - start
    if ts[-1] < solver.t:
        ts.append(float(solver.t))
        ys.append(np.asarray(solver.y).copy())
        ints.append(acc.copy())
        ints_abs.append(acc_abs.copy())
    return Integration(
        t=np.asarray(ts),
        y=np.asarray(ys),
        integrals=np.asarray(ints).reshape(len(ts), m),
        abs_integrals=np.asarray(ints_abs).reshape(len(ts), m),
        status=status,
        nfev=int(solver.nfev),
        njev=int(solver.njev),
        nlu=int(solver.nlu),
        n_steps=n_steps,
        wall_time=wall,
        method=method,
        rtol=rtol,
        atol=atol,
        crossings=crossings,
    )
