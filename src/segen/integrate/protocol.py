"""What an integration records, written once for every integrator of segen.

Both integrators, the compiled banded BDF (:mod:`segen.integrate.engine`) and the
adapter of scipy's methods (:mod:`segen.integrate.solver`), record outputs, sign
changes and the steady state after every accepted step with the functions of this
module. The integrals of the integrands are each integrator's own: the engine's BDF
formula integrates them as quadrature components (one evaluation a step, and the
integral of the rate of an energy linear in the state equal to its change up to the
Newton residual: :func:`segen.integrate.engine._quadrature_step`); scipy's methods,
whose formulas the adapter cannot reach, by the Lobatto rule on their dense output:

* **quadrature** (:func:`lobatto_step`, scipy's methods): the integrands integrated
  over the step by 4-point Gauss-Lobatto quadrature of the step's dense output (nodes
  :data:`LOBATTO_NODES`, exact to degree 5, the highest order of BDF's interpolant);
  the end values are shared by neighbouring steps, so a step costs three new
  integrand evaluations (two inside, one at the end);
* **outputs** (:func:`partial_integrals_into`, scipy's methods; the engine takes the
  dense output of its integrals): the state at a requested time from
  the dense output, and the integrals up to that time from the cubic through the
  step's four quadrature nodes (:func:`cubic_weights`): no new evaluation, fourth
  order on the part of a step, and at the step's end the Lobatto rule itself;
* **sign changes** (:func:`sign_change_candidate`, :func:`locate_sign_change`): a
  sign change of a watched function between step ends, confirmed at the start of the
  watched interval and located by root finding on the dense output
  (:func:`segen.integrate.roots.bracketed_root`);
* **steady state** (:func:`steady_test`): the :class:`SteadyCriterion` on the mean
  rate of the step.

Why the Lobatto scheme for scipy's path: an output time costs no integrand
evaluation, where a 3-point Gauss-Legendre rule on the partial step would cost three,
for the same order on a step (both integrate the BDF interpolant's cubic part exactly
and agree to far below a budget residual).

The functions are compiled (the engine calls them from its compiled loop) and
called from Python by the adapter; :class:`Integration` is the result of both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from segen.core.jit import jit
from segen.integrate.roots import bracketed_root

__all__ = ["Integration", "SignChange", "SolverError", "SteadyCriterion", "LOBATTO_NODES",
           "LOBATTO_WEIGHTS", "cubic_weights", "lobatto_step", "partial_integrals_into",
           "sign_change_candidate", "locate_sign_change", "steady_test", "new_checkpoints"]

FloatArray = NDArray[np.float64]

#: Gauss-Lobatto nodes on [0, 1] of the step quadrature [1].
LOBATTO_NODES = np.array([0.0, 0.5 - 0.5 / np.sqrt(5.0), 0.5 + 0.5 / np.sqrt(5.0), 1.0])
#: The weights of the 4-point Gauss-Lobatto rule on [0, 1] [1].
LOBATTO_WEIGHTS = np.array([1.0, 5.0, 5.0, 1.0]) / 12.0
#: Checkpoints a steady test keeps (each one a doubling of t: far more than a run needs).
CHECKPOINTS = 4096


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


@dataclass(frozen=True)
class SteadyCriterion:
    """Stop when every group of unknowns has relaxed to ``tol`` (docs/model.md section 4).

    The unknowns are interleaved in ``G = len(time_scales)`` groups (component i is in
    group ``i mod G``). A mode relaxing with time scale T is ``T |dq/dt|`` from its
    limit, so the test passes at the first step after ``t_min`` where, for every group
    g, ``max_i |dy_i/dt| * safety * T_g <= tol``, the rate being the mean rate of the
    last step. Both integrators evaluate it by :func:`steady_test` on
    :meth:`as_array`. For ``measured_group`` the time scale is ``max(T_g, min(T_meas, cap
    T_g))``, ``T_meas`` the decay time of its largest rate measured over the last
    doubling of t (checkpoints taken each time t doubles).

    Attributes
    ----------
    time_scales : tuple of float
        ``T_g`` per group [same unit as t].
    tol : float
        Accuracy wanted of the steady unknowns [unit of y].
    t_min : float
        No test before this time.
    safety : float
        Safety factor.
    measured_group : int or None
        The group whose decay time is measured.
    cap : float
        Largest ``T_meas / T_g`` used.
    """

    time_scales: tuple[float, ...]
    tol: float
    t_min: float = 0.0
    safety: float = 3.0
    measured_group: int | None = None
    cap: float = 100.0

    def as_array(self) -> FloatArray:
        """``[t_min, tol, safety, cap, measured group (-1: none), G, T_0, ...]`` (compiled form)."""
        g = -1 if self.measured_group is None else int(self.measured_group)
        return np.array([self.t_min, self.tol, self.safety, self.cap, g,
                         len(self.time_scales), *self.time_scales], dtype=float)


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
    rates : the integrands at ``t``, shape (len(t), m), where the integrator kept them
        (:func:`segen.integrate.engine.integrate_banded`); else None.
    n_rejected : rejected step attempts (failed Newton iterations and error tests), where
        the integrator counts them (the compiled engine); else None.
    n_rescales : rescalings of the difference arrays (state and quadrature, one count
        for both) for a new step size or order (scipy's ``change_D``), where the
        integrator counts them (the compiled engine); else None.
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
    rates: FloatArray | None = None
    n_rejected: int | None = None
    n_rescales: int | None = None

    @property
    def steady(self) -> bool:
        return self.status == "steady"


# --- quadrature and outputs ------------------------------------------------------------


@jit
def lobatto_step(nodes, h, acc, acc_abs):
    """Add the integrals over a step of length ``h`` to ``acc`` and ``acc_abs``.

    ``nodes`` (4, m) holds the integrands at the :data:`LOBATTO_NODES` of the step;
    ``acc_abs`` accumulates the integrals of their absolute values (a budget
    residual's scale).
    """
    Q = LOBATTO_NODES.size
    for i in range(acc.size):
        s = sa = 0.0
        for q in range(Q):
            s += LOBATTO_WEIGHTS[q] * nodes[q, i]
            sa += LOBATTO_WEIGHTS[q] * abs(nodes[q, i])
        acc[i] += h * s
        acc_abs[i] += h * sa


@jit
def cubic_weights(s):
    """``int_0^s L_q(x) dx`` for the Lagrange cubics on the Lobatto nodes of [0, 1]."""
    x = LOBATTO_NODES
    Q = x.size
    w = np.zeros(Q)
    for q in range(Q):
        # coefficients of prod_{r != q} (x - x_r) / (x_q - x_r), integrated to s
        poly = np.zeros(Q)
        poly[0] = 1.0
        deg = 0
        den = 1.0
        for r in range(Q):
            if r == q:
                continue
            den *= x[q] - x[r]
            new = np.zeros(Q)
            for k in range(deg + 1):
                new[k + 1] += poly[k]
                new[k] -= x[r] * poly[k]
            poly = new
            deg += 1
        v = 0.0
        for k in range(Q):
            v += poly[k] * s ** (k + 1) / (k + 1)
        w[q] = v / den
    return w


@jit
def partial_integrals_into(nodes, s, h, acc, acc_abs, integral, abs_integral):
    """Integrals from 0 to the fraction ``s`` of the last step, into the two rows.

    ``acc``/``acc_abs`` hold the integrals to the step's end (after :func:`lobatto_step`);
    the part of the step after ``s`` is subtracted with the weights of the cubic
    through the four nodes (:func:`cubic_weights`).
    """
    w = cubic_weights(s)
    for i in range(acc.size):
        si = sa = 0.0
        for q in range(w.size):
            si += w[q] * nodes[q, i]
            sa += w[q] * abs(nodes[q, i])
        full = sa_full = 0.0
        for q in range(w.size):
            full += LOBATTO_WEIGHTS[q] * nodes[q, i]
            sa_full += LOBATTO_WEIGHTS[q] * abs(nodes[q, i])
        integral[i] = acc[i] - h * full + h * si
        abs_integral[i] = acc_abs[i] - h * sa_full + h * sa


# --- sign changes ------------------------------------------------------------------------


@jit
def sign_change_candidate(g_old, g_new, t_new, t_min, direction):
    """True if a watched function changed sign between step ends in the watched way.

    ``g_old``/``g_new`` are its values at the step's ends, ``t_new`` the step's end,
    ``t_min`` the start of the watched interval and ``direction`` -1 (positive to
    negative), +1 (the reverse) or 0 (both). :func:`locate_sign_change` confirms it.
    """
    if t_new <= t_min or not (np.sign(g_old) * np.sign(g_new) < 0):
        return False
    if direction != 0 and np.sign(g_new - g_old) != np.sign(direction):
        return False
    return True


def locate_sign_change(g: Callable[[float], float], g_new: float, t_old: float,
                       t_new: float, t_min: float) -> float | None:
    """The time of a :func:`sign_change_candidate` in the step ``[t_old, t_new]``, or None.

    ``g(t)`` is the watched function on the step's dense output. The search starts at
    ``max(t_old, t_min)``; if ``g`` has the sign of ``g_new`` there, the change lies
    before ``t_min`` and None is returned. The root is located to ``1e-12 t_new`` by
    :func:`segen.integrate.roots.bracketed_root` (not ``scipy.optimize.brentq``, whose
    import would cost more start-up time than a short run spends integrating).
    """
    a = max(t_old, t_min)
    if np.sign(g(a)) == np.sign(g_new):
        return None
    return bracketed_root(g, a, t_new, xtol=1e-12 * t_new)


# --- steady state ------------------------------------------------------------------------


def new_checkpoints() -> FloatArray:
    """The empty checkpoint record of :func:`steady_test` (one per run)."""
    return np.zeros(1 + 2 * CHECKPOINTS)


@jit
def steady_test(t, t_old, y, y_old, sp, chk):
    """The :class:`SteadyCriterion` on the mean rate of the step ``[t_old, t]``.

    ``y_old`` and ``y`` are the states at the step's ends; the rate of group g is
    ``max_i |y_i - y_old_i| / (t - t_old)`` over its unknowns.

    ``sp`` is :meth:`SteadyCriterion.as_array` (``[t_min, tol, safety, cap, measured
    group, n_groups, T_0, T_1, ...]``); ``chk = [count, t_0, r_0, t_1, r_1, ...]`` the
    checkpoints of the measured group, updated in place (start from zeros,
    :func:`new_checkpoints`).
    """
    if t < sp[0]:
        return False
    G = int(sp[5])
    meas = int(sp[4])
    dt = t - t_old
    ok = True
    for g in range(G):
        r = 0.0
        for i in range(g, y.size, G):
            v = abs(y[i] - y_old[i])
            if v > r:
                r = v
        r /= dt  # max |dy| / dt = max |dy / dt| exactly (rounded division is monotone)
        T = sp[6 + g]
        if g == meas:
            n = int(chk[0])
            if n == 0 or t >= 2.0 * chk[1 + 2 * (n - 1)]:
                if 1 + 2 * n + 1 < chk.size:
                    chk[1 + 2 * n] = t
                    chk[2 + 2 * n] = r
                    chk[0] = n + 1
                    n += 1
            k = -1
            for j in range(n):
                if chk[1 + 2 * j] <= 0.5 * t:
                    k = j
            if k >= 0:
                t_c, r_c = chk[1 + 2 * k], chk[2 + 2 * k]
                T_meas = (t - t_c) / np.log(r_c / r) if 0 < r < r_c else np.inf
                T = max(T, min(T_meas, sp[3] * T))
        if not (r * sp[2] * T <= sp[1]):
            ok = False
    return ok
