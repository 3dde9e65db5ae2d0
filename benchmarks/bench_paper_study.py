"""Wall time of ``segen paper``: the paper's study end to end, into a fresh directory.

The study is src/segen/studies/paper.toml as shipped (400 cells, every run again at
800 cells for the resolution check, rtol = 1e-8): 36 runs in parallel over the
cores, then the tables, fits, figures and report. The command is run as a user runs
it, a new process (start-up and loading of the compiled kernels included), into a
temporary directory so that no finished run is reused; ``--repeat`` times, median
reported, with the CPU time of all its processes (on a shared machine the wall time depends
on the other jobs; on an idle one it is about the CPU time over the cores plus the
serial report) and the per-run solver times from ``summary.csv``.

Run: ``python benchmarks/bench_paper_study.py [--repeat 1] [--bound 20]``.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def time_once(keep: Path | None) -> tuple[float, float, list[dict[str, str]]]:
    """One study: (wall seconds, CPU seconds of the whole process tree, summary rows)."""
    out = Path(tempfile.mkdtemp(prefix="segen-paper-"))
    try:
        c0 = _children_cpu()
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "segen.cli", "paper", "-o", str(out)],
                       check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        cpu = _children_cpu() - c0
        with open(out / "summary.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        if keep is not None:
            shutil.copytree(out, keep, dirs_exist_ok=True)
        return wall, cpu, rows
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--bound", type=float, default=20.0, help="the bound to check [s]")
    ap.add_argument("--keep", type=Path, help="copy the last study's results here")
    args = ap.parse_args(argv)
    print(f"segen paper, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    walls, cpus = [], []
    rows: list[dict[str, str]] = []
    for _ in range(args.repeat):
        wall, cpu, rows = time_once(args.keep)
        walls.append(wall)
        cpus.append(cpu)
        print(f"  wall {wall:.1f} s, CPU {cpu:.1f} s (all processes)", flush=True)
    med = statistics.median(walls)
    runs = sorted(rows, key=lambda r: -float(r.get("wall_time_s") or 0.0))
    print("slowest runs (solver wall time as recorded in summary.csv):")
    for r in runs[:4]:
        print(f"  mu0 = {r['mu0']}, R = {r['size_ratio']}: {float(r['wall_time_s']):.2f} s, "
              f"{r.get('n_steps', '?')} steps, th end {float(r['t_end']):.3g}")
    total = sum(float(r.get("wall_time_s") or 0.0) for r in rows)
    print(f"median wall time {med:.1f} s (bound {args.bound:g} s), CPU "
          f"{statistics.median(cpus):.1f} s over {os.cpu_count()} cores; sum of the "
          f"{len(rows)} runs' solver times {total:.1f} s (the resolution-check runs at "
          "twice the cells are not in summary.csv)")
    return 0 if med <= args.bound else 1


if __name__ == "__main__":
    raise SystemExit(main())
