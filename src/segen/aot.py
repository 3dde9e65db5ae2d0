"""Ahead-of-time compiled twins of the kernels a run calls from Python.

Why: a process pays about 0.6 s the first time it calls any numba function (numba
installs its typing and lowering registries, importing scipy.linalg on the way, then
loads each cached function), more than a whole 200-cell run. The run itself needs
only ten compiled entry points from Python: the run loop and, for its set-up and
its result, the right-hand side, the Jacobian, the face kernel, the budget terms, the
dense output, the steady test, the scaled norm of the initial step, and the friction
law and its slope (for the time scales). This module compiles those ten, with
everything they call, into one extension module (``numba.pycc``), which Python imports
like any other: calling it involves no numba machinery, so a run that uses it never
touches numba beyond its import.

* **Same code**: the twins are built from the same compiled functions, through
  one-line forwarders (so each function keeps the compiler options of
  :mod:`segen.jit`), and are called with the same arguments; their results agree with
  the just-in-time compiled functions to the last bit (tested).
* **Built once** per version of the sources: the module's name carries a hash of the
  compiled modules' source files, numba's, numpy's and Python's versions, so an edited
  source is never run stale. ``segen compile`` builds it (about 10 s once the
  kernels are compiled; :mod:`segen.aot_build`), and ``segen run`` does on its first
  use. The file goes next to
  numba's cache: ``$SEGEN_AOT_DIR``, else the package's ``__pycache__`` if writable,
  else ``~/.cache/segen``.
* **Optional**: building needs a C compiler (numba.pycc compiles its helpers and links
  a shared library); where the build fails, the failure is remembered (a marker file)
  and every call goes to the just-in-time compiled function, as it does while the
  twins are not built or with ``SEGEN_AOT=0``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import sysconfig
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["call", "twins", "module_path", "failed_marker", "source_key", "describe", "bypassed",
           "forget", "KEY", "TWINS", "SOURCES"]

#: The compiled functions that a run calls from Python: (the module of segen whose
#: namespace the call looks them up in, name).
TWINS = (
    ("stepper", "_run"), ("stepper", "_rates"), ("stepper", "_steady"),
    ("stepper", "_dense"), ("bdf", "_rms"),
    ("model", "_rhs_kernel"), ("model", "_jacobian_kernel"), ("model", "_face_kernel"),
    ("rheology", "friction_scalar"), ("rheology", "friction_derivative_scalar"),
)
#: The modules whose compiled code the twins contain.
SOURCES = ("jit", "rheology", "segregation", "model", "energetics", "bdf", "stepper")

_UNSET: Any = object()
_module: Any = _UNSET
_signatures: dict[str, str] = {}  # name -> repr(describe(args)) the twin was built for
_building = False


def source_key() -> str:
    """Hash of the compiled modules' sources as they are on disk now, with numba's,
    numpy's and Python's versions (the name of a build of the twins)."""
    import numba
    import numpy

    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in SOURCES:
        h.update((here / f"{name}.py").read_bytes())
    for part in (numba.__version__, numpy.__version__, sys.version, platform.machine()):
        h.update(part.encode())
    return h.hexdigest()[:16]


#: The key of the code this process runs: taken when the compiled modules are first
#: imported (they import this module first), so that a source saved later, while the
#: process runs, neither selects nor names twins of code it does not have.
KEY = source_key()


def _directory() -> Path | None:
    """Where the twins live: ``$SEGEN_AOT_DIR``, the package's ``__pycache__`` if it
    can be written, else ``~/.cache/segen``; None if none can be told."""
    env = os.environ.get("SEGEN_AOT_DIR")
    if env:
        return Path(env)
    here = Path(__file__).parent / "__pycache__"
    if os.access(here if here.exists() else here.parent, os.W_OK):
        return here
    try:
        return Path.home() / ".cache" / "segen"
    except (RuntimeError, KeyError):  # no home directory to be found
        return None


def module_path() -> Path | None:
    """Where the twins of this process's code are (or would be) [path]; None if there
    is no place for them."""
    folder = _directory()
    if folder is None:
        return None
    return folder / f"segen_twins_{KEY}{sysconfig.get_config_var('EXT_SUFFIX')}"


def failed_marker() -> Path | None:
    """The file that records a failed build of this code's twins."""
    path = module_path()
    return None if path is None else path.with_name(path.name.split(".")[0] + ".failed")


def twins() -> Any:
    """The extension module of twins for the current sources, or None if not built.

    Looked up once per process; ``SEGEN_AOT=0`` disables it.
    """
    global _module
    if _building or os.environ.get("SEGEN_AOT") == "0":
        return None
    if _module is _UNSET:
        _module = None
        path = module_path()
        sidecar = None if path is None else path.with_name(path.name.split(".")[0] + ".json")
        if path is not None and sidecar is not None and path.exists() and sidecar.exists():
            import importlib.machinery
            import importlib.util

            name = path.name.split(".")[0]
            loader = importlib.machinery.ExtensionFileLoader(name, str(path))
            spec = importlib.util.spec_from_file_location(name, path, loader=loader)
            try:
                assert spec is not None
                mod = importlib.util.module_from_spec(spec)
                loader.exec_module(mod)
                _signatures.clear()
                _signatures.update(json.loads(sidecar.read_text()))
                _module = mod
            except Exception as e:  # noqa: BLE001 - a damaged file: run without twins
                warnings.warn(f"segen: cannot load {path} ({e}); using the JIT kernels",
                              RuntimeWarning, stacklevel=2)
    return _module


@contextmanager
def bypassed() -> Iterator[None]:
    """Inside, :func:`call` goes to the numba functions (to fill numba's cache, or to
    record the argument types a build exports)."""
    global _building
    before, _building = _building, True
    try:
        yield
    finally:
        _building = before


def forget() -> None:
    """Look the twins up again at the next call (after a build, or a new folder)."""
    global _module
    _module = _UNSET


def describe(x: Any) -> Any:
    """What a compiled function's argument conversion depends on, as plain values.

    Arrays by dtype, dimensions and C order; numbers by their numpy dtype; tuples by
    class and items. A twin is called only with arguments described as those it was
    built for: its conversion does not check them (another dtype is read as raw memory).
    """
    import numpy as np

    if isinstance(x, np.ndarray):
        return ("array", x.dtype.str, x.ndim, bool(x.flags.c_contiguous))
    if isinstance(x, tuple):
        return (type(x).__name__, tuple(describe(v) for v in x))
    if isinstance(x, (bool, int, float, np.generic)):
        return np.asarray(x).dtype.str
    return type(x).__qualname__


def call(function: Any, *args: Any) -> Any:
    """``function(*args)``, through its twin when the twins are built for these types.

    Parameters
    ----------
    function : numba dispatcher
        One of :data:`TWINS`.
    *args
        Its arguments. With arguments of other types than those the twin was built
        for (:func:`_describe`), ``function`` itself is called.
    """
    mod = twins()
    if mod is not None:
        name = function.py_func.__name__
        if _signatures.get(name) == repr(describe(args)):
            return getattr(mod, name)(*args)
    return function(*args)
