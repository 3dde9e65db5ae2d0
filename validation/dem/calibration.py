"""Closure families across the DEM reference runs: the table and figures of calibrate.

    python validation/dem/calibration.py validation/dem -o validation/dem/calibration
        [--families trewhela2021,schlick2015,...] [--exclude 'atlas_*'] [--jobs N]
        [--from-table] [-q]

Every sub-folder of the first argument with a ``fields.nc`` (and its ``run.json``) is a
run; every family is fitted to each run, and each family's constants fitted jointly to
the other runs predict the held-out one (``segen.calibrate.selection``,
``docs/calibrate.md``). Writes ``table.md``, ``table.csv``, ``table.json`` and the
figures ``phi_RUN.png`` (the DEM's phi(z, t) against the run's best family) and
``rms_families.png``. Works from the committed fields: no LAMMPS. Bad input exits 2
with one line, as the segen command does.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import sys


def main(argv: list[str] | None = None) -> int:
    from segen.calibrate.selection import (
        DEFAULT_FAMILIES,
        dem_run_folders,
        read_selection,
        run_data,
        select,
        write_selection,
    )
    from segen.core.errors import InputError

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="folder of DEM run folders (validation/dem)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--families", default=",".join(DEFAULT_FAMILIES),
                   help="comma-separated families (default: %(default)s)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes for the fits (default %(default)s)")
    p.add_argument("--exclude", action="append", default=[], metavar="PATTERN",
                   help="leave out the run folders whose name matches this shell pattern "
                        "(repeatable; make dem leaves out 'atlas_*')")
    p.add_argument("--from-table", action="store_true", help="no fits: write the table "
                   "and figures again from OUT/table.json (a solve per figure)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args(argv)
    try:
        families = [f.strip() for f in args.families.split(",") if f.strip()]
        if args.jobs < 1:
            raise InputError(f"--jobs {args.jobs}: must be at least 1")
        folders = [f for f in dem_run_folders(args.folder)
                   if not any(fnmatch.fnmatchcase(f.name, x) for x in args.exclude)]
        if not folders:
            raise InputError(f"{args.folder}: every run folder is excluded "
                             f"({', '.join(args.exclude)})")
        runs = [run_data(f) for f in folders]
        if not args.quiet:
            print(f"calibration: {len(families)} families x {len(runs)} runs "
                  f"({', '.join(r.name for r in runs)}), {args.jobs} process(es)",
                  file=sys.stderr, flush=True)
        if args.from_table:
            sel = read_selection(os.path.join(args.out, "table.json"))
            by_name = {r.name: r for r in runs}
            missing = [n for n in sel.runs if n not in by_name]
            if missing:
                raise InputError(f"the table's run(s) {', '.join(missing)} are not in "
                                 f"{args.folder}")
            runs = [by_name[n] for n in sel.runs]
        else:
            sel = select(runs, families, jobs=args.jobs, progress=None if args.quiet else (
                lambda line: print(f"calibration: {line}", file=sys.stderr, flush=True)))
        for path in write_selection(sel, runs, args.out):
            if not args.quiet:
                print(f"calibration: wrote {path}", file=sys.stderr)
    except InputError as e:
        print(f"calibration: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
