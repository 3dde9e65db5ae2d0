"""The kinds of error segen raises, so that a caller can tell bad input from a failure.

* :class:`InputError` -- the input is wrong (a parameter out of range, a malformed file,
  an unknown option). The CLI reports it in one line with exit status 2. It subclasses
  :class:`ValueError`, so ``except ValueError`` keeps working for library users.
* :class:`SolverError` (the integrator failed), :class:`StudyError` (some runs of a
  study failed), a failed root find, an I/O error -- a failure of the computation
  (exit status 1), reported with what to try.

They live here, in a module that imports nothing, so that the command line can catch
them without importing the numerical modules (start-up time).
"""

from __future__ import annotations

__all__ = ["InputError", "SolverError", "StudyError"]


class InputError(ValueError):
    """Bad input from the user: a value, file or option that segen cannot accept.

    The message names the offending field, variable or option and the problem, in one
    line (no traceback is shown by the CLI).
    """


class SolverError(RuntimeError):
    """The integrator failed; the message names the time reached, the reason and a remedy.

    Also importable as ``segen.solver.SolverError``.
    """

    def __init__(self, message: str, t_reached: float = float("nan"), reason: str = "") -> None:
        super().__init__(message)
        self.t_reached = t_reached
        self.reason = reason

    def __reduce__(self) -> tuple[type, tuple[str, float, str]]:
        # picklable, so that a failure in a worker process arrives intact
        return (SolverError, (str(self), self.t_reached, self.reason))


class StudyError(RuntimeError):
    """Some runs of a study failed; the others were written and reported.

    Also importable as ``segen.study.StudyError``.
    """
