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

__all__ = ["build", "ensure_built"]


def _forwarder(target: Any, n_args: int) -> Callable[..., Any]:
    """``def f(a0, ..., an): return target(a0, ..., an)`` for numba.pycc to export."""
    names = ", ".join(f"a{i}" for i in range(n_args))
    namespace: dict[str, Any] = {"target": target}
    exec(f"def forward({names}):\n    return target({names})\n", namespace)  # noqa: S102
    return namespace["forward"]


def build(*, quiet: bool = True) -> Path:
    """Compile the twins of the current sources (if they are not built yet).

    The argument types are those of a real run: a short run (20 cells) goes through
    the just-in-time compiled functions first (compiling them if needed), then again
    with each of :data:`TWINS` wrapped to record its arguments, and each is exported
    with the signature of the overload that call used.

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
    Exception
        Whatever the build raised (no compiler, no setuptools); a marker file then
        keeps :func:`ensure_built` from trying again for these sources.
    """
    path = aot.module_path()
    if path.exists():
        return path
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
                described[key[1]] = repr(aot._describe(args))
            return d(*args)
        record.py_func = d.py_func  # type: ignore[attr-defined]
        return record

    originals = {key: getattr(mods[key[0]], key[1]) for key in aot.TWINS}
    aot._building = True
    try:
        with warnings.catch_warnings():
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
        path.parent.mkdir(parents=True, exist_ok=True)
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
        aot.failed_marker().unlink(missing_ok=True)
    except Exception:
        aot.failed_marker().parent.mkdir(parents=True, exist_ok=True)
        aot.failed_marker().touch()
        raise
    finally:
        aot._building = False
    aot._module = aot._UNSET  # look it up again
    return path


def ensure_built() -> Path | None:
    """:func:`build` unless built, disabled (``SEGEN_AOT=0``) or failed before.

    Returns the module's path, or None (the run then uses the JIT kernels); a failed
    build prints one line to stderr and is not retried for these sources.
    """
    if os.environ.get("SEGEN_AOT") == "0":
        return None
    path = aot.module_path()
    if path.exists():
        return path
    if aot.failed_marker().exists():
        return None
    print("segen: compiling the run's kernels ahead of time (once, about 10 s)...",
          file=sys.stderr, flush=True)
    try:
        return build()
    except Exception as e:  # noqa: BLE001 - optional: the JIT kernels do the same work
        print(f"segen: ahead-of-time compilation failed ({type(e).__name__}: {e}); the "
              "just-in-time kernels are used", file=sys.stderr)
        return None
