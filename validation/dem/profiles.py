"""Velocity, stress and inertial-number profiles of a DEM run folder, from its dumps.

Usage: python validation/dem/profiles.py [--from S] [--to S] [--dz DZ] dem-runs/NAME [...]
(with segen importable, for a run still going: its numbers are then derived from its
config.toml)

Over the dumps with plate strain (u0 t / gap) in [S_from, S_to] (default: the second
half of the record) the grains are binned by the height of their centres above the
wall's centre plane, in bins of DZ (0.5 d_l) up to one d_l below the plate's mean
centre plane.  Per bin: the mean streamwise velocity over u0 (mass-weighted), the
small grains' volume fraction, the pressure p = -(trace of the contact stress)/3 plus
the kinetic part from the velocity fluctuations, the shear stress -sigma_xz (contact
part), mu = tau/p, the shear rate d<vx>/dz (centred differences of the bin means) and
the local inertial number

    I(z) = gammadot d(z) / sqrt(p(z)/rho)

with d(z) the volume-weighted mean diameter of the grains in the bin and rho the
grain density (1).  The stress of a bin is the sum of its grains' ``c_stress`` over
the bin's volume (each contact's virial split between its two grains).  The
interior is the bins between 1 d_l above the wall and 1 d_l below the plate.
Prints a table per folder and one summary line (``summary:``), machine-readable.
"""

import argparse
import json

import numpy as np


def frames(path):
    with open(path) as fh:
        chunks = fh.read().split("ITEM: TIMESTEP\n")[1:]
    for chunk in chunks:
        lines = chunk.splitlines()
        yield int(lines[0]), np.array([ln.split() for ln in lines[8:]], float)


def plate_rows(path):
    """The numeric rows of ``plate.txt``, the first of each step, in order.

    A run resumed from a restart file and still going has the header again and the
    restart's step twice (``segen dem`` tidies the table when the run ends).
    """
    rows, seen = [], set()
    for line in open(path):
        fields = line.split()
        try:
            values = [float(v) for v in fields]
        except ValueError:
            continue  # a header
        if values and values[0] not in seen:
            seen.add(values[0])
            rows.append(values)
    return np.array(rows, ndmin=2)


def profiles(folder, s_from=None, s_to=None, dz=0.5):
    try:
        r = json.load(open(f"{folder}/run.json"))
    except FileNotFoundError:
        # a run still going: the derived numbers from its config.toml
        from segen.dem.config import cell_numbers, load_config
        cfg = load_config(f"{folder}/config.toml")
        r = {"config": cfg.to_dict(), "numbers": cell_numbers(cfg).to_dict()}
    n = r["numbers"]
    u0, dt, gap = n["plate_velocity"], n["timestep"], r["config"]["gap"]
    lx, ly = n["Lx"], n["Ly"]
    plate = plate_rows(f"{folder}/plate.txt")
    steps, data = zip(*frames(f"{folder}/dumps/particles.dump"), strict=True)
    strain = np.array(steps) * dt * u0 / gap
    end = strain[-1]
    s_from = end / 2 if s_from is None else s_from
    s_to = end if s_to is None else s_to
    sel = [k for k, s in enumerate(strain) if s_from <= s <= s_to]
    zp = np.interp(np.array(steps)[sel], plate[:, 0], plate[:, 2]).mean()
    edges = np.arange(0.0, zp - 0.5 + 1e-9, dz)
    nb = len(edges) - 1
    small = r["small_types"][0] if "small_types" in r else 3
    acc = {k: np.zeros(nb) for k in ("m", "mvx", "mv2", "vol", "vols", "vold", "sp", "sxz")}

    def weights(z, d):
        # fraction of each grain's volume in each bin (sphere slices), grains x bins
        a = d[:, None] / 2
        h = np.clip(edges[None, :] - z[:, None], -a, a)
        f = (3 * a ** 2 * h - h ** 3 + 2 * a ** 3) / (4 * a ** 3)
        return np.diff(f, axis=1)

    cache = []
    for k in sel:
        a = data[k]
        w = weights(a[:, 6], a[:, 2])
        cache.append(w)
        m, d = a[:, 3], a[:, 2]
        vol = np.pi / 6 * d ** 3
        acc["m"] += m @ w
        acc["mvx"] += (m * a[:, 7]) @ w
        acc["vol"] += vol @ w
        acc["vols"] += (vol * (a[:, 1] == small)) @ w
        acc["vold"] += (vol * d) @ w
        acc["sp"] += (-(a[:, 10] + a[:, 11] + a[:, 12]) / 3) @ w
        acc["sxz"] += a[:, 14] @ w
    nf = len(sel)
    vbin = lx * ly * dz * nf
    vx = acc["mvx"] / acc["m"]
    # kinetic pressure from the fluctuations about the bin means
    for k, w in zip(sel, cache, strict=True):
        a = data[k]
        vloc = w @ vx / np.maximum(w.sum(axis=1), 1e-12)
        dv2 = (a[:, 7] - vloc) ** 2 + a[:, 8] ** 2 + a[:, 9] ** 2
        acc["mv2"] += (a[:, 3] * dv2) @ w
    p = (acc["sp"] + acc["mv2"] / 3) / vbin
    tau = np.abs(acc["sxz"]) / vbin
    zc = 0.5 * (edges[1:] + edges[:-1])
    gd = np.gradient(vx, zc)
    dmean = acc["vold"] / acc["vol"]
    inertial = np.abs(gd) * dmean / np.sqrt(p)
    out = dict(folder=folder, strain_from=float(strain[sel[0]]), strain_to=float(strain[sel[-1]]),
               frames=nf, z_plate=float(zp), u0=u0, P0=n["pressure"],
               z=zc, vx_u0=vx / u0, phi_s=acc["vols"] / acc["vol"], solid=acc["vol"] / vbin,
               p=p, tau=tau, mu=tau / p, gammadot=gd, I=inertial)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--from", dest="s_from", type=float)
    ap.add_argument("--to", dest="s_to", type=float)
    ap.add_argument("--dz", type=float, default=0.5)
    ap.add_argument("--quiet", action="store_true", help="summary lines only")
    args = ap.parse_args()
    for f in args.folders:
        o = profiles(f, args.s_from, args.s_to, args.dz)
        z = o["z"]
        inner = (z > 1.0) & (z < o["z_plate"] - 2.0)
        if not args.quiet:
            print(f"{f}: strain {o['strain_from']:.0f}-{o['strain_to']:.0f} ({o['frames']} dumps), "
                  f"plate at z = {o['z_plate']:.2f}, P0 = {o['P0']:.2f}")
            print("    z   vx/u0  phi_s  solid      p    mu   gammadot       I")
            for k in range(len(z)):
                print(f"  {z[k]:4.2f}  {o['vx_u0'][k]:6.3f}  {o['phi_s'][k]:5.2f}"
                      f"  {o['solid'][k]:5.2f}  {o['p'][k]:6.2f}  {o['mu'][k]:5.3f}"
                      f"  {o['gammadot'][k]:8.4f}  {o['I'][k]:7.4f}")
        ii, mu = o["I"][inner], o["mu"][inner]
        v = [np.interp(h, z, o["vx_u0"]) for h in (0.75, 2.0, 4.0)] + [o["vx_u0"][-1]]
        print(f"summary: {f} strain {o['strain_from']:.0f}-{o['strain_to']:.0f} "
              f"vx/u0 at z=0.75,2,4,top: {' '.join(f'{x:.3f}' for x in v)}; "
              f"interior I min {ii.min():.4f} median {np.median(ii):.4f} max {ii.max():.4f}; "
              f"mu interior {mu.min():.3f}-{mu.max():.3f}")

if __name__ == "__main__":
    main()
