"""Building the ahead-of-time twins of :mod:`segen.aot` (``segen compile``).

Separate from :mod:`segen.aot`, which the kernels' modules import to call the twins:
building runs a short simulation, so it imports the whole run path.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import aot

__all__ = ["build", "ensure_built", "BuildSkipped"]


def _forwarder(target: Any, n_args: int) -> Callable[..., Any]:
    """``def f(a0, ..., an): return target(a0, ..., an)`` for numba.pycc to export."""
    names = ", ".join(f"a{i}" for i in range(n_args))
    namespace: dict[str, Any] = {"target": target}
    exec(f"def forward({names}):\n    return target({names})\n", namespace)  # noqa: S102
    return namespace["forward"]


class BuildSkipped(RuntimeError):
    """The twins are not built now (no place for them, or another process builds them)."""


def _place() -> Path:
    path = aot.module_path()
    if path is None:
        raise BuildSkipped("no folder for them (set SEGEN_AOT_DIR)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BuildSkipped(f"cannot create {path.parent} ({e.strerror or e})") from None
    if not os.access(path.parent, os.W_OK):
        raise BuildSkipped(f"{path.parent} cannot be written")
    return path


def _record_failure() -> None:
    marker = aot.failed_marker()
    try:
        if marker is not None:
            marker.touch()
    except OSError:  # a folder that cannot be written was refused before: nothing to keep
        pass


def build(*, quiet: bool = True) -> Path:
    """Compile the twins of this process's code (if they are not built yet).

    The argument types are those of a real run: a short run (20 cells) goes through
    the just-in-time compiled functions first (compiling them if needed), then again
    with each of :data:`segen.aot.TWINS` wrapped to record its arguments, and each is
    exported with the signature of the overload that call used. One build at a time
    per folder (a lock file); the files are renamed into place, so a reader never sees
    a partial one.

    Parameters
    ----------
    quiet : bool
        Suppress the compiler's output.

    Returns
    -------
    pathlib.Path
        The extension module.

    Raises
    ------
    BuildSkipped
        If there is no folder that can be written, another process is building the
        twins, or the sources on disk are not the code this process runs (they were
        saved after it imported them: the twins would be named for code they do not
        contain).
    Exception
        Whatever the build raised (no compiler, no setuptools); a marker file then
        keeps :func:`ensure_built` from trying again for these sources.
    """
    import fcntl

    path = _place()
    if path.exists():
        return path
    if aot.source_key() != aot.KEY:
        raise BuildSkipped("the sources changed since this process imported them; "
                           "build from a new process")
    with open(path.with_name(path.name.split(".")[0] + ".lock"), "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BuildSkipped("another process is building them") from None
        if path.exists():  # built while this process waited for the lock
            return path
        return _build(path, quiet)


def _build(path: Path, quiet: bool) -> Path:
    """The build itself, into ``path`` (its folder exists and is writable)."""
    import importlib

    import numba
    with warnings.catch_warnings():  # pycc is "pending deprecation": see docs/performance.md
        warnings.simplefilter("ignore")
        from numba.pycc import CC

    from .parameters import paper_parameters
    from .simulation import run_summary

    mods = {m: importlib.import_module(f"segen.{m}") for m, _ in aot.TWINS}
    seen: dict[tuple[str, str], tuple[Any, ...]] = {}
    described: dict[str, str] = {}

    def recorder(key: tuple[str, str], d: Any) -> Any:
        def record(*args: Any) -> Any:
            if key not in seen:
                seen[key] = tuple(numba.typeof(a) for a in args)
                described[key[1]] = repr(aot.describe(args))
            return d(*args)
        record.py_func = d.py_func  # type: ignore[attr-defined]
        return record

    originals = {key: getattr(mods[key[0]], key[1]) for key in aot.TWINS}
    try:
        with aot.bypassed(), warnings.catch_warnings():  # through the numba functions
            warnings.simplefilter("ignore")
            prm = paper_parameters(0.8, 2.5)
            run_summary(prm, n_cells=20, rtol=1e-5)  # compile or load, unrecorded
            for key, d in originals.items():
                setattr(mods[key[0]], key[1], recorder(key, d))
            try:
                run_summary(prm, n_cells=20, rtol=1e-5)
            finally:
                for key, d in originals.items():
                    setattr(mods[key[0]], key[1], d)
        missing = [".".join(k) for k in aot.TWINS if k not in seen]
        if missing:
            raise RuntimeError(f"the run did not call {', '.join(missing)}")
        name = path.name.split(".")[0]
        with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
            cc = CC(name)
            cc.output_dir = tmp
            cc.verbose = not quiet
            for key, argtypes in seen.items():
                d = originals[key]
                ret = d.overloads[argtypes].signature.return_type
                cc.export(key[1], ret(*argtypes))(_forwarder(d, len(argtypes)))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
                cc.compile()
            built = Path(tmp) / path.name
            sidecar = Path(tmp) / (name + ".json")
            sidecar.write_text(json.dumps(described, indent=1))
            # atomic, the types first: a concurrent build writes the same files
            os.replace(sidecar, path.with_name(sidecar.name))
            os.replace(built, path)
        marker = aot.failed_marker()
        if marker is not None:
            marker.unlink(missing_ok=True)
    except Exception:
        _record_failure()
        raise
    aot.forget()  # look it up again
    return path


def ensure_built() -> Path | None:
    """:func:`build` unless built, disabled (``SEGEN_AOT=0``) or failed before.

    Returns the module's path, or None (the run then uses the JIT kernels). A build
    that fails prints one line to stderr and is not retried for these sources; one
    that is skipped (:class:`BuildSkipped`: no writable folder, another process
    building, sources changed) says nothing.
    """
    if os.environ.get("SEGEN_AOT") == "0":
        return None
    path, marker = aot.module_path(), aot.failed_marker()
    if path is None or marker is None:
        return None
    if path.exists():
        return path
    if marker.exists():
        return None
    try:
        _place()
    except BuildSkipped:
        return None
    print("segen: compiling the run's kernels ahead of time (once, about 10 s)...",
          file=sys.stderr, flush=True)
    try:
        return build()
    except BuildSkipped:
        return None
    except Exception as e:  # noqa: BLE001 - optional: the JIT kernels do the same work
        print(f"segen: ahead-of-time compilation failed ({type(e).__name__}: {e}); the "
              "just-in-time kernels are used", file=sys.stderr)
        return None
