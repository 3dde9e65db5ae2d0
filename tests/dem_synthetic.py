"""A synthetic DEM run directory in the engine's output contract, for the tests.

Grains in a periodic box (``units lj``, d_l = 1) move with a linear streamwise profile
and an Ornstein-Uhlenbeck vertical velocity, the small ones with a downward drift; the
positions are integrated on a fine internal step, and the snapshots record the
instantaneous velocities, as a DEM dump does. Walls reflect grains elastically (the
velocity flips), so displacement and velocity stay consistent. The per-atom stress is
a lithostatic pressure with a shear stress ``mu p``, in LAMMPS's sign and with its
full-velocity kinetic term.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

RHO_LJ = 6.0 / math.pi  # large-grain mass 1
G_LJ = 1.0
PHI_B = 0.58
SI = {"si_length_m": 1.0e-3, "si_density_kg_m3": 2500.0, "si_gravity_m_s2": 9.81}


def make_run(directory, *, gap=6.0, lx=5.0, ly=5.0, shear_rate=0.4, n_snap=50,
             interval=4.0, substeps=40, drift=0.012, sigma_w=0.2, tau_c=0.5,
             dilation=0.0, seed=0, stress=True):
    """Write ``run.json``, ``plate.txt`` and ``dumps/particles.dump``; returns the dir."""
    rng = np.random.default_rng(seed)
    d = Path(directory)
    (d / "dumps").mkdir(parents=True, exist_ok=True)
    v_l, v_s = math.pi / 6, math.pi / 6 / 8
    n_l = int(round(0.5 * PHI_B * lx * ly * gap / v_l))
    n_s = int(round(0.5 * PHI_B * lx * ly * gap / v_s))
    n = n_l + n_s
    diam = np.concatenate([np.ones(n_l), np.full(n_s, 0.5)])
    small = diam < 0.75
    r = diam / 2
    # normally graded: small on top
    z = np.where(small, rng.uniform(gap / 2, gap - r), rng.uniform(r, gap / 2))
    x, y = rng.uniform(0, lx, n), rng.uniform(0, ly, n)
    w_fl = rng.normal(0, sigma_w, n)
    mass = RHO_LJ * math.pi / 6 * diam**3
    W = PHI_B * RHO_LJ * G_LJ * gap
    P0 = 4.5 * W
    dt = interval / substeps
    a = math.exp(-dt / tau_c)
    snaps = []
    t = 0.0
    for k in range(n_snap):
        top = gap * (1 + dilation * math.sin(2 * math.pi * t / (n_snap * interval)))
        u = shear_rate * z * (gap / top)
        w = w_fl - drift * small + dilation * z / gap * (2 * math.pi / (n_snap * interval)) \
            * gap * math.cos(2 * math.pi * t / (n_snap * interval))
        snaps.append((k * substeps, x % lx, y.copy(), z.copy(), u.copy(), w.copy(), top))
        for _ in range(substeps):
            w_fl = a * w_fl + math.sqrt(1 - a * a) * sigma_w * rng.normal(size=n)
            top = gap * (1 + dilation * math.sin(2 * math.pi * t / (n_snap * interval)))
            w = w_fl - drift * small + dilation * z / gap * (2 * math.pi / (n_snap * interval)) \
                * gap * math.cos(2 * math.pi * t / (n_snap * interval))
            z = z + w * dt
            lo_hit, hi_hit = z < r, z > top - r
            z = np.where(lo_hit, 2 * r - z, z)
            z = np.where(hi_hit, 2 * (top - r) - z, z)
            # elastic reflection: the whole vertical velocity flips
            w_fl = np.where(lo_hit | hi_hit, w_fl - 2 * w, w_fl)
            x = x + shear_rate * z * dt
            t += dt
    cols = ["id", "type", "diameter", "mass", "x", "y", "z", "vx", "vy", "vz"]
    if stress:
        cols += [f"c_stress[{k}]" for k in range(1, 7)]
    with open(d / "dumps" / "particles.dump", "w") as fh:
        for step, xs, ys, zs, us, ws, top in snaps:
            fh.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\n"
                     f"ITEM: BOX BOUNDS pp pp ff\n0 {lx}\n0 {ly}\n-1 {gap + 2}\n"
                     "ITEM: ATOMS " + " ".join(cols) + "\n")
            vel = np.stack([us, np.zeros(n), ws], axis=1)
            p = P0 + PHI_B * RHO_LJ * G_LJ * (top - zs)
            V = math.pi / 6 * diam**3
            sig = np.stack([-p, -p, -p, 0 * p, 0.45 * p, 0 * p], axis=1) * (V / PHI_B)[:, None]
            for j, (aa, bb) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
                sig[:, j] -= mass * vel[:, aa] * vel[:, bb]
            data = [np.arange(1, n + 1), np.where(small, 2, 1), diam, mass, xs, ys, zs,
                    vel[:, 0], vel[:, 1], vel[:, 2]]
            if stress:
                data += [sig[:, j] for j in range(6)]
            np.savetxt(fh, np.stack(data, axis=1), fmt="%.10g")
    run = {"d_s": 0.5, "d_l": 1.0, "grain_density": RHO_LJ, "gravity": G_LJ, "P0": P0,
           "u0": shear_rate * gap, "gap": gap, "Lx": lx, "Ly": ly, "timestep": dt,
           "dump_interval": substeps, "seed": seed, "lammps_version": "synthetic",
           "small_types": [2], "large_types": [1], **SI}
    (d / "run.json").write_text(json.dumps(run))
    with open(d / "plate.txt", "w") as fh:
        fh.write("step time z_plate vx_plate fx fz\n")
        for step, *_rest, top in snaps:
            fh.write(f"{step} {step * dt} {top} {shear_rate * gap * 1.25} "
                     f"{-0.45 * P0 * lx * ly} {-P0 * lx * ly}\n")
    (d / "DONE").write_text("")
    return d
