"""The ``segen dem`` command: parse, call :func:`segen.dem.run.run_dem`, report.

Kept apart from :mod:`segen.cli.main` so that the main command-line module holds only the
registration and dispatch lines; nothing heavy is imported until the command runs.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "main"]


def _ranks(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def register(sub: Any) -> None:
    """Add the ``dem`` subcommand to the subparsers ``sub`` of ``segen``."""
    p = sub.add_parser("dem", help="run the shear cell as a discrete-element simulation "
                       "in LAMMPS (pip install 'segen[dem]')",
                       description="Write the LAMMPS input of a DEM shear cell from a "
                       "TOML configuration ([grains], [cell], [contact], [run], [si]), "
                       "run it, and write DIR/run.json, DIR/plate.txt, DIR/energy.txt, "
                       "DIR/dumps/particles.dump and DIR/DONE. A folder holding an "
                       "interrupted run of the same configuration is resumed from its last "
                       "restart; one holding a run of another configuration is refused.")
    p.add_argument("config", type=Path, help="DEM configuration (TOML)")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--dry-run", action="store_true", help="write DIR/in.cell and "
                   "DIR/config.toml and print the derived numbers, without running LAMMPS")
    p.add_argument("--force", action="store_true", help="run again from the start even if DIR "
                   "holds a finished or interrupted run (of this or another configuration)")
    p.add_argument("--np", type=_ranks, default=1, metavar="N", help="MPI ranks (the mpich "
                   "wheel's mpiexec; the ranks split x and y); default 1, in this process")
    p.add_argument("--record", type=Path, metavar="DEST", help="afterwards copy in.cell, "
                   "config.toml, run.json, plate.txt, energy.txt and a summary of the LAMMPS "
                   "log to DEST "
                   "(for version control; the dumps stay in DIR)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")


def main(args: argparse.Namespace) -> int:
    """Run ``segen dem``; bad input raises :class:`segen.core.errors.InputError` (exit 2)."""
    from segen.dem.config import cell_numbers, load_config

    cfg = load_config(args.config)
    numbers = cell_numbers(cfg)
    out: Path = args.output
    if out.exists() and not out.is_dir():
        from segen.core.errors import InputError

        raise InputError(f"output {str(out)!r} exists and is not a folder")
    if args.dry_run:
        from segen import __version__
        from segen.dem.lammps_input import lammps_input
        from segen.dem.run import config_toml

        out.mkdir(parents=True, exist_ok=True)
        (out / "in.cell").write_text(lammps_input(cfg, version_note=f"segen {__version__}"))
        (out / "config.toml").write_text(config_toml(cfg))
        print(json.dumps(numbers.to_dict(), indent=2))
        print(f"written: {out / 'in.cell'} (not run)")
        return 0
    from .run import PROGRESS, DemError, folder_state, log_to_stderr, record_run, run_dem

    if args.force:
        import shutil

        for name in ("DONE", "restart"):
            target = out / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
    # a folder with another configuration's run is refused (InputError: exit 2)
    state, step = folder_state(cfg, out) if out.exists() else ("new", 0)
    if state == "finished":
        print(f"{out}: already finished with this configuration (DONE exists); use --force "
              "to run again")
        if args.record:
            record_run(out, args.record)
            print(f"recorded: {args.record}")
        return 0
    if state == "resume":
        print(f"{out}: resuming an interrupted run from shear step {step} of "
              f"{numbers.shear_steps} (strain {cfg.strain * step / numbers.shear_steps:.4g} "
              f"of {cfg.strain:g})", file=sys.stderr)

    if not args.quiet:
        log_to_stderr()

    from segen.core.signals import Interrupted, stop_signals

    # The command line already turns the stop signals into Interrupted; the block is
    # here for a caller that does not (segen.core.signals: once only, and not lost in
    # a finaliser).
    try:
        with stop_signals():
            res = run_dem(cfg, out, nprocs=args.np, quiet=args.quiet)
    except DemError as e:
        print(f"segen: DEM run failed: {e}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Interrupted) as e:
        code = e.exit_status if isinstance(e, Interrupted) else 128 + signal.SIGINT
        where = (f"at shear step {PROGRESS.step} of {PROGRESS.total}" if PROGRESS.total
                 else "before the shear")
        kept = (f"the last restart is at step {PROGRESS.restart_step}"
                if PROGRESS.restart_step else "no restart file yet")
        if args.np > 1:
            where, kept = "(MPI ranks stopped)", "restart files are in DIR/restart"
        print(f"segen dem: interrupted {where}; {kept}: run the same command again to "
              "resume", file=sys.stderr)
        return code
    rel = (res.plate_pressure_mean - res.pressure) / res.pressure
    print(f"{out}: {numbers.n_small} small + {numbers.n_large} large grains, "
          f"{cfg.strain:g} strain units in {res.wall_time_s:.1f} s; plate pressure "
          f"{res.plate_pressure_mean:.4g} (P0 {res.pressure:.4g}, {rel:+.2%}), "
          f"gap {res.gap_mean:.3f} d_l")
    if args.record:
        record_run(out, args.record)
        print(f"recorded: {args.record}")
    return 0
