"""Stop signals and child processes: a clean message for the user, no orphan behind.

* :func:`stop_signals` turns SIGINT, SIGTERM and SIGHUP into :class:`Interrupted` in the
  main thread while a command runs, so that every ``finally`` and ``except
  BaseException`` on the way (a temporary file, a pool of processes) is run and the
  command ends with one line and the conventional status ``128 + signal number`` (130
  SIGINT, 143 SIGTERM, 129 SIGHUP). SIGINT is not left to Python's
  :class:`KeyboardInterrupt`: a KeyboardInterrupt that passes through Python code run
  by ``PyRun_String`` (as in the initialisation of some compiled modules, which numba's
  cache triggers when it imports scipy) sets CPython's
  ``_Py_UnhandledKeyboardInterrupt``, even if it is caught further out, and the
  interpreter of ``python -m`` then ends itself by SIGINT at exit whatever status it
  was given: the exit status would depend on where the signal landed.
* :func:`die_with_parent` makes a forked child end when its parent does, however the
  parent dies (SIGKILL included): ``prctl(PR_SET_PDEATHSIG)`` on Linux, and everywhere a
  watchdog thread that polls the parent's pid.

Standard library only; imported by the command line before anything heavy.
"""

from __future__ import annotations

import _thread
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Final

__all__ = ["Interrupted", "stop_signals", "signal_name", "die_with_parent",
           "child_signals"]

#: How often the watchdog of :func:`die_with_parent` looks at the parent [s].
WATCH_PERIOD: Final = 0.5
#: Seconds a child has, once stopped or once its parent is gone, to end cleanly before
#: it is ended.
STOP_GRACE: Final = 5.0
#: Seconds after which a stop that Python dropped (raised in a finaliser) is sent again.
DROPPED_STOP_RETRY: Final = 0.05


class Interrupted(BaseException):
    """A stop signal (SIGTERM, SIGHUP) received while a command ran.

    A BaseException, like :class:`KeyboardInterrupt`, so that no ``except Exception``
    of a computation takes it for a failure.

    Parameters
    ----------
    signum : int
        The signal's number.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        """The conventional exit status, ``128 + signum``."""
        return 128 + self.signum


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for 15, and so on."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


@contextmanager
def stop_signals() -> Iterator[None]:
    """While in the block, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` (main thread).

    Only the first signal raises: a second one while the first is being handled (the
    temporary files removed, child processes stopped) is not allowed to cut that
    cleanup short. The previous handlers are restored at the end. Outside the main
    thread (where Python cannot install handlers) the block runs unchanged. SIGINT is
    caught here rather than left to :class:`KeyboardInterrupt`, whose exit status
    CPython can override (the module docstring). A stop that lands where Python prints
    an exception and drops it (a ``__del__``, as llvmlite's while numba compiles or
    loads its cache; a weakref or ctypes callback) reaches :data:`sys.unraisablehook`,
    which this block replaces: the same signal is sent again
    :data:`DROPPED_STOP_RETRY` seconds later, from a bare thread, and not after the
    block has ended.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = False
    active = True

    def handler(signum: int, frame: Any) -> None:
        nonlocal raised
        if not raised:
            raised = True
            raise Interrupted(signum)

    def resend(signum: int) -> None:  # in a bare thread: no lock of `threading` taken
        time.sleep(DROPPED_STOP_RETRY)
        if active:
            os.kill(os.getpid(), signum)

    previous_hook = sys.unraisablehook

    def unraisable(info: Any) -> None:
        nonlocal raised
        if active and isinstance(info.exc_value, Interrupted):
            # Python dropped the stop (raised in a __del__, a weakref or ctypes callback,
            # where exceptions are printed and lost): the same signal is sent again
            # once that code is done, to be raised where it can propagate.
            raised = False
            _thread.start_new_thread(resend, (info.exc_value.signum,))
            return
        previous_hook(info)

    previous: dict[int, Any] = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        signum = getattr(signal, name, None)
        if signum is not None:
            previous[signum] = signal.signal(signum, handler)
    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        active = False
        sys.unraisablehook = previous_hook
        for signum, old in previous.items():
            signal.signal(signum, old)


def child_signals() -> None:
    """The signal handling of a forked helper process (a figure being drawn).

    SIGINT is ignored (Ctrl-C reaches the whole process group; the parent decides and
    stops its children); SIGTERM and SIGHUP end the child through :class:`SystemExit`,
    so that its temporary files are removed on the way out. A child still alive
    :data:`STOP_GRACE` seconds later ends outright (``os._exit``, from a bare thread):
    the exit can be lost (a :class:`SystemExit` raised in a finaliser is printed and
    dropped) or stuck (an idle pool worker was seen waiting forever for the task queue's
    lock, left taken by the other worker as it ended), and the parent waits for its
    children.
    """
    def end_if_stuck(status: int) -> None:  # in a bare thread: no lock of `threading`
        time.sleep(STOP_GRACE)
        os._exit(status)

    def leave(signum: int, frame: Any) -> None:
        signal.signal(signum, signal.SIG_IGN)  # once: the cleanup is not cut short
        _thread.start_new_thread(end_if_stuck, (128 + signum,))
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        signum = getattr(signal, name, None)
        if signum is not None:
            signal.signal(signum, leave)


def die_with_parent(parent: int) -> None:
    """Make this (child) process end when the process ``parent`` does, however it dies.

    On Linux the kernel sends SIGTERM at the parent's death (``PR_SET_PDEATHSIG``,
    through ctypes); everywhere a daemon thread checks every :data:`WATCH_PERIOD`
    seconds that the parent is still this process's parent, and if not sends SIGTERM
    to this process (a clean exit, see :func:`child_signals`), then after
    :data:`STOP_GRACE` seconds ends it outright.

    Parameters
    ----------
    parent : int
        The pid of the parent, read by the parent before the fork (a child that reads
        it itself could read its new parent, init, if the parent is already gone).
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watchdog below still works
    if os.getppid() != parent:  # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)  # the clean exit of child_signals

    def watchdog() -> None:
        while os.getppid() == parent:
            time.sleep(WATCH_PERIOD)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(STOP_GRACE)
        # still here: the clean exit is stuck, and an orphan must not stay
        os.kill(os.getpid(), getattr(signal, "SIGKILL", signal.SIGTERM))

    threading.Thread(target=watchdog, name="segen-parent-watch", daemon=True).start()
