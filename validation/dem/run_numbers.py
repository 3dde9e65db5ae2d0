"""Numbers quoted in validation/dem/README.md, from finished DEM run folders.

Usage: python validation/dem/run_numbers.py dem-runs/r2_pw4.5 [more run folders]

For each folder (made by ``segen dem``): the wall-clock time, the separation of the
species' mean heights ``z_s - z_l`` [d_l] at the start, at quarters of the shear and over
the last ten dumps; over the last quarter of the dumps the mean streamwise velocity over
u0 and the small grains' volume fraction in four height bands; the slip at the plate
(last quarter) and at the wall (first eighth); then the plate's means over the second
half of the shear from ``run.json``.  It reads the dumps with a
plain parser (the columns are those of ``segen.dem.lammps_input.DUMP_COLUMNS``).
"""

import json
import sys

import numpy as np


def frames(path):
    with open(path) as fh:
        chunks = fh.read().split("ITEM: TIMESTEP\n")[1:]
    for chunk in chunks:
        lines = chunk.splitlines()
        yield int(lines[0]), np.array([ln.split() for ln in lines[8:]], float)


def main(folder):
    r = json.load(open(f"{folder}/run.json"))
    steps, data = zip(*frames(f"{folder}/dumps/particles.dump"), strict=True)
    strain = np.array(steps) * r["timestep"] * r["u0"] / r["gap"]
    small = r["small_types"][0]
    sep = np.array([a[a[:, 1] == small, 6].mean() - a[a[:, 1] != small, 6].mean()
                    for a in data])

    def at(s):
        return sep[np.argmin(abs(strain - s))]

    end = strain[-1]
    print(f"{folder}: {r['n_small']} small + {r['n_large']} large, wall {r['wall_time_s'] / 60:.1f}"
          f" min; z_s - z_l: start {sep[0]:.2f}, strain {end / 4:.0f}: {at(end / 4):.2f}, "
          f"{end / 2:.0f}: {at(end / 2):.2f}, {3 * end / 4:.0f}: {at(3 * end / 4):.2f}, "
          f"end {np.mean(sep[-10:]):.2f}")
    a = np.vstack(data[-len(data) // 4:])
    z, vx, small_grain, vol = a[:, 6], a[:, 7] / r["u0"], a[:, 1] == small, a[:, 2] ** 3
    for lo, hi in [(0, 2), (2, 4), (4, 6), (6, 8)]:
        m = (z >= lo) & (z < hi)
        phi = (vol[m] * small_grain[m]).sum() / vol[m].sum()
        print(f"  last quarter, z in [{lo}, {hi}): vx/u0 = {vx[m].mean():.3f}, "
              f"small volume fraction {phi:.2f}")
    # slip: grains within 1 d_l of the plate's centre plane over the last quarter, and
    # within 1 d_l of the wall's over the first eighth of the shear
    plate = np.loadtxt(f"{folder}/plate.txt", skiprows=1, ndmin=2)
    n = len(data)
    top = [a[a[:, 6] > np.interp(st, plate[:, 0], plate[:, 2]) - 1.0, 7].mean()
           for st, a in zip(steps[-n // 4:], data[-n // 4:], strict=True)]
    bottom = [a[a[:, 6] < 1.0, 7].mean() for a in data[:n // 8]]
    print(f"  vx/u0 within 1 d_l of the plate, last quarter: {np.mean(top) / r['u0']:.3f}; "
          f"within 1 d_l of the wall, first eighth: {np.mean(bottom) / r['u0']:.3f}")
    s = r["summary_second_half"]
    print(f"  plate, second half: pressure {s['plate_pressure_mean']:.4f} +- "
          f"{s['plate_pressure_stderr']:.4f} (P0 {r['P0']:.4f}), friction "
          f"{s['friction_mean']:.4f}, gap {s['gap_mean']:.3f}")


if __name__ == "__main__":
    for folder in sys.argv[1:]:
        main(folder)
