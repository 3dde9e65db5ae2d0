"""How segen compiles its kernels: one decorator, one set of compiler options.

Every compiled function of segen (the constitutive laws, the face kernels, the budget
terms, the banded BDF and the run loop) is ``@jit``:

* ``cache=True``: compiled once, on first use after installation, into the package's
  ``__pycache__`` (or numba's user cache directory), and loaded from there by every
  later process (``docs/performance.md``, "Compiled code and its cache");
* ``error_model="numpy"``: a floating-point division by zero gives ``inf`` or
  ``nan``, as IEEE arithmetic and numpy do, instead of raising ``ZeroDivisionError``
  as Python does. Python's rule puts a test and an exit path after every division;
  in the face loops those kept the compiler from dropping results that are not used
  (the closure laws return their partial derivatives as well) and from scheduling the
  arithmetic freely, and removing them halves the cost of the right-hand side and of
  the budget terms (6.1 -> 2.9 and 7.3 -> 3.6 microseconds at 200 cells). No kernel
  relies on the exception: the divisions that can meet a zero are guarded, and a
  non-finite right-hand side makes the Newton iteration fail, so that the step is
  retried smaller (``segen.solver.SolverError`` if it cannot succeed).

Floating-point semantics are otherwise unchanged (no ``fastmath``: no reassociation,
no approximate functions).
"""

from __future__ import annotations

from numba import njit

__all__ = ["jit"]

#: The decorator of every compiled function in segen.
jit = njit(cache=True, error_model="numpy")
