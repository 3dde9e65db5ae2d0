"""Command-line interface: thin — parse, call the library, write.

``segen run``    one shear-cell run (flags, or a TOML file with ``--config``)
``segen paper``  the paper's study: 18 runs, figures, fits and report
``segen sweep``  any study described by a TOML file
``segen info``   the parameter table and the regularisation choices

Every bad input and every solver failure ends in one line on stderr and a non-zero
exit status (2 for bad input, 1 for a failed computation), never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from . import __version__
from .parameters import REGULARISATIONS, Parameters, describe, paper_parameters

__all__ = ["main", "run_config"]

RUN_KEYS = ("cells", "initial", "method", "rtol", "atol", "steady_tol", "t_max", "max_wall_time")


class UsageError(Exception):
    """Bad input from the user (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 2:
        raise argparse.ArgumentTypeError(f"{v} must be at least 2")
    return v


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return v


def _add_model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="TOML file with [material], [rheology], "
                   "[closures], [cell] and [run] tables; flags override it")
    p.add_argument("--mu0", type=_float, help="wall friction coefficient mu0 (sets h) [1]")
    p.add_argument("--size-ratio", type=_float, help="size ratio R = d_l/d_s [1]")
    p.add_argument("--phi-mean", type=_float, help="mean small-grain concentration [1]")
    p.add_argument("--cells", type=_positive_int, help="number of cells (default 200)")
    p.add_argument("--initial", help="graded (default), mixed, inverse, or a .npy/.txt file "
                   "of cell values of phi")
    p.add_argument("--pressure", choices=("constant", "lithostatic"))
    p.add_argument("--top", choices=("velocity", "stress"), help="top boundary condition")
    p.add_argument("--rheology", choices=REGULARISATIONS, help="mu(I) regularisation choice")
    p.add_argument("--method", choices=("BandedBDF", "BDF", "Radau", "LSODA"),
                   help="stiff integrator (default BandedBDF: scipy's BDF algorithm with "
                   "compiled banded linear algebra)")
    p.add_argument("--rtol", type=_float, help="relative tolerance (default 1e-8)")
    p.add_argument("--atol", type=_float, help="absolute tolerance (default rtol/100)")
    p.add_argument("--steady-tol", type=_float, help="accuracy wanted of the steady fields "
                   "(default 1e-9)")
    p.add_argument("--t-max", type=_float, help="time limit in h/u0 (default 1e8)")


def _build_parser() -> _Parser:
    parser = _Parser(prog="segen", description="Energetics of particle-size segregation "
                     "in a sheared bidisperse granular layer.")
    parser.add_argument("--version", action="version", version=f"segen {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    run = sub.add_parser("run", help="integrate one shear-cell run to steady state")
    _add_model_options(run)
    run.add_argument("-o", "--output", type=Path, help="write the run to this netCDF file")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    paper = sub.add_parser("paper", help="reproduce the paper's study (18 runs, figures, report)")
    paper.add_argument("-o", "--output", type=Path, default=Path("results"))
    paper.add_argument("--cells", type=_positive_int, help="override the study resolution")
    paper.add_argument("--jobs", type=int, help="parallel workers (default: number of cores)")
    paper.add_argument("--dask", help="run on a Dask scheduler at this address ('local' "
                       "starts a local cluster)")
    paper.add_argument("--max-wall-time", type=_float, help="stop the study cleanly after "
                       "this many seconds (exit status 124; rerun to resume)")
    sweep = sub.add_parser("sweep", help="run a study described by a TOML file")
    sweep.add_argument("study", type=Path, help="study TOML file")
    sweep.add_argument("-o", "--output", type=Path, help="output folder (default: from file)")
    sweep.add_argument("--jobs", type=int, help="parallel workers (default: number of cores)")
    sweep.add_argument("--dask", help="Dask scheduler address, or 'local'")
    sweep.add_argument("--max-wall-time", type=_float, help="stop the study cleanly after "
                       "this many seconds (exit status 124; rerun to resume)")
    sub.add_parser("info", help="print the parameter table and the regularisation choices")
    return parser


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise UsageError(f"config file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"config file {str(path)!r} is not valid TOML: {e}") from None


def run_config(
    config: dict[str, Any], overrides: dict[str, Any]
) -> tuple[Parameters, dict[str, Any]]:
    """Parameters and run options from a config mapping and flag overrides.

    ``config`` has optional tables ``material``, ``rheology``, ``closures``, ``cell``
    (fields of the dataclasses of :mod:`segen.parameters`) and ``run``
    (:data:`RUN_KEYS`); ``overrides`` use flag names (``mu0``, ``size_ratio``...).
    """
    unknown = set(config) - {"material", "rheology", "closures", "cell", "run"}
    if unknown:
        raise UsageError(f"unknown config table(s): {', '.join(sorted(unknown))}")
    for g in ("material", "rheology", "closures", "cell", "run"):
        if not isinstance(config.get(g, {}), dict):
            raise UsageError(f"config: [{g}] must be a table")
    groups = {g: dict(config.get(g, {})) for g in ("material", "rheology", "closures", "cell")}
    run = dict(config.get("run", {}))
    bad = set(run) - set(RUN_KEYS)
    if bad:
        raise UsageError(f"unknown [run] key(s): {', '.join(sorted(bad))}")
    flag_to_field = {
        "mu0": ("cell", "mu0"), "size_ratio": ("material", "size_ratio"),
        "phi_mean": ("cell", "phi_mean"), "pressure": ("cell", "pressure"),
        "top": ("cell", "top"), "rheology": ("rheology", "regularisation"),
    }
    for flag, value in overrides.items():
        if value is None:
            continue
        if flag in flag_to_field:
            g, f = flag_to_field[flag]
            groups[g][f] = value
        elif flag in RUN_KEYS:
            run[flag] = value
    from .simulation import check_run_options

    check_run_options({("n_cells" if k == "cells" else k): v for k, v in run.items()
                       if not (k == "initial" and v is None)})
    base = paper_parameters().to_dict()
    for g, vals in groups.items():
        base[g].update(vals)
    return Parameters.from_dict(base), run


def _initial(spec: Any, n_cells: int) -> Any:
    if spec is None or spec in ("graded", "mixed", "inverse"):
        return spec or "graded"
    path = Path(str(spec))
    if not path.exists():
        raise UsageError(f"--initial {spec!r} is neither graded, mixed, inverse nor a file")
    try:
        arr = np.load(path) if path.suffix == ".npy" else np.loadtxt(path)
    except (OSError, ValueError) as e:
        raise UsageError(f"cannot read initial profile {str(path)!r}: {e}") from None
    arr = np.asarray(arr, dtype=float).ravel()
    if arr.size != n_cells:
        raise UsageError(f"initial profile has {arr.size} values, but --cells is {n_cells}")
    return arr


def _cmd_run(args: argparse.Namespace) -> int:
    from .io import save, summary_of
    from .simulation import DEFAULT_CELLS, simulate

    config = _read_toml(args.config) if args.config else {}
    overrides = {k: getattr(args, k) for k in (
        "mu0", "size_ratio", "phi_mean", "pressure", "top", "rheology", "cells", "initial",
        "method", "rtol", "atol", "steady_tol", "t_max")}
    prm, run = run_config(config, overrides)
    n_cells = int(run.pop("cells", DEFAULT_CELLS))
    initial = _initial(run.pop("initial", None), n_cells)
    bar = None
    progress = None
    if not (args.quiet or args.json) and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=None, unit=" steps", desc="segen run", file=sys.stderr)

        def progress(t: float) -> None:
            bar.update(1)
            bar.set_postfix_str(f"th = {t:.3g}", refresh=False)

    try:
        ds = simulate(prm, n_cells=n_cells, initial=initial, progress=progress, **run)
    finally:
        if bar is not None:
            bar.close()
    if args.output:
        save(ds, args.output)
    s = summary_of(ds)
    if args.json:
        print(json.dumps(s))
    else:
        print(_summary_text(s))
        if args.output:
            print(f"written: {args.output}")
    return 0


def _summary_text(s: dict[str, Any]) -> str:
    rows = [
        ("mu0, R", f"{s['mu0']}, {s['size_ratio']}"),
        ("h [m]", f"{s['h']:.5g}"),
        ("status", f"{s['status']} at th = {s['t_end']:.4g} ({s['t_end_s']:.4g} s)"),
        ("E_gp, E_k", f"{s['E_gp']:.6g}, {s['E_k']:.6g}"),
        ("Ri", f"{s['Ri']:.6g}"),
        ("M", f"{s['M']:.6g}"),
        ("Pe, Sc, Pe_sr", f"{s['Pe']:.4g}, {s['Sc']:.4g}, {s['Pe_sr']:.4g}"),
        ("phase time [th]", "none" if s["phase_time"] is None else f"{s['phase_time']:.5g}"),
        ("budget residuals", f"GPE {s['budget_residual_gp']:.2e}, KE {s['budget_residual_k']:.2e}"),
        ("mass error", f"{s['mass_error']:.2e}"),
        ("cost", f"{s['n_cells']} cells, {s['n_steps']} steps, nfev {s['nfev']}, "
                 f"{s['wall_time_s']:.2f} s"),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def _cmd_info(args: argparse.Namespace) -> int:
    from .parameters import Rheology
    from .rheology import friction, friction_derivative, friction_high, regularisation_constants

    prm = paper_parameters()
    print("Parameters of the paper (table tab:params); h from mu0 = 0.8")
    for name, sym, val, units, long in describe(prm):
        print(f"  {name:<32} {sym:<8} {val!s:<22} {units:<7} {long}")
    print(f"  {'depth h (derived)':<32} {'h':<8} {prm.depth:<22.6g} {'m':<7}")
    print("\nRegularisation of mu(I) (MODEL.md section 3)")
    print(f"  {'choice':<12} {'I1':>12} {'A':>12} {'value jump':>12} {'slope jump':>12}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for choice in REGULARISATIONS:
            rh = Rheology(regularisation=choice)
            I1, A = regularisation_constants(rh)
            jump = float(friction_high(I1, rh) - friction(I1, rh))
            s_lo = float(friction_derivative(I1, rh))
            s_hi = float(friction_derivative(I1 * (1 + 1e-13), rh))
            print(f"  {choice:<12} {I1:>12.6g} {A:>12.6g} {jump:>12.3e} {s_hi / s_lo - 1:>12.3%}")
    return 0


def _cmd_study(args: argparse.Namespace, paper: bool) -> int:
    from .executor import StudyLocked, StudyStopped
    from .study import load_study, paper_study_path, run_study

    path = paper_study_path() if paper else args.study
    study = load_study(path)
    out = args.output or Path(study.output or "results")
    overrides = {"cells": getattr(args, "cells", None)}
    if args.max_wall_time is not None and args.max_wall_time <= 0:
        raise UsageError(f"--max-wall-time {args.max_wall_time:g} must be positive [s]")
    try:
        result = run_study(study, out, jobs=args.jobs, dask=args.dask,
                           max_wall_time=args.max_wall_time, **overrides)
    except StudyStopped as e:  # signal or wall-clock limit: 130 / 143 / 124, see docs/faults.md
        print(f"segen: {e}", file=sys.stderr)
        return e.exit_status
    except StudyLocked as e:
        print(f"segen: {e}", file=sys.stderr)
        return 1
    print(f"{study.name}: {len(result.get('rows', []))} runs "
          f"(+{len(result.get('check_rows', []))} resolution checks) in "
          f"{result['elapsed_s']:.1f} s; report: {result['report']}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``segen`` console script."""
    from .solver import SolverError
    from .study import StudyError

    parser = _build_parser()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=FutureWarning)
        warnings.showwarning = _one_line_warning
        try:
            args = parser.parse_args(argv)
            if args.command is None:
                parser.print_help()
                return 2
            if args.command == "run":
                return _cmd_run(args)
            if args.command == "info":
                return _cmd_info(args)
            return _cmd_study(args, paper=args.command == "paper")
        except UsageError as e:
            print(f"segen: error: {e}", file=sys.stderr)
            return 2
        except ValueError as e:
            print(f"segen: error: {e}", file=sys.stderr)
            return 2
        except SolverError as e:
            print(f"segen: solver failed: {e}", file=sys.stderr)
            return 1
        except StudyError as e:
            print(f"segen: {e}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("segen: interrupted", file=sys.stderr)
            return 130
        except OSError as e:
            print(f"segen: error: {e}", file=sys.stderr)
            return 1


def _one_line_warning(message: Any, category: Any, filename: str, lineno: int,
                      file: Any = None, line: Any = None) -> None:
    print(f"segen: warning: {message}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
