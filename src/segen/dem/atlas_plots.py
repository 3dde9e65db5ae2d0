"""Figures of the DEM atlas report (``segen dem-atlas``): the paper's Figure 3 with DEM
points beside segen's continuum runs, the dissipation against height, the phases.

Only drawing here: the numbers come from :mod:`segen.dem.energetics` (the rows of
:func:`segen.dem.atlas.analyse_run`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atlas_figures"]


def _finite(*v: Any) -> bool:
    return all(x is not None and isinstance(x, (int, float)) and math.isfinite(x) and x > 0
               for x in v)


def _label(r: Mapping[str, Any]) -> str:
    i = r.get("plate_inertial_number")
    return f"R {r['size_ratio']:g}" + (f", I {i:g}" if i is not None else "")


def atlas_figures(out: Path, rows: Sequence[Mapping[str, Any]], fit: Any,
                  by_level: Mapping[float, Any] | None = None) -> dict[str, str]:
    """Write the atlas figures into ``figures/`` (Figure 3, dissipation, phases, I(z),
    and the continuum's distance from the grains where ``compare.json`` gives it).

    Parameters
    ----------
    out : path
        The report folder.
    rows : sequence of mapping
        The runs' numbers (:func:`segen.dem.atlas.analyse_run`).
    fit : segen.dem.energetics.PowerLawFit or None
        The fit of Ri against Pe_sr on the DEM points.
    by_level : mapping, optional
        Plate I [1] to the fit over that level's runs (:func:`segen.dem.atlas.fits_by_level`),
        drawn dashed over the level's range of Pe_sr.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    colours = [f"C{k % 10}" for k in range(len(rows))]

    # --- Figure 3: partition, Ri(Pe_sr), M(Pe) ---------------------------------------
    fig, ax = plt.subplots(1, 3, figsize=(14, 5.8), layout="constrained")
    for r, c in zip(rows, colours, strict=True):
        s = r.get("continuum") or {}
        if _finite(r["Pe_sr"]):
            ax[0].semilogx(r["Pe_sr"], r["E_gp_fraction"], "o", color="C0", ms=7)
            ax[0].semilogx(r["Pe_sr"], 1 - r["E_gp_fraction"], "o", color="C3", ms=7)
            ax[1].loglog(r["Pe_sr"], r["Ri"], "o", color=c, ms=7, label=f"DEM {_label(r)}")
        if _finite(s.get("Pe_sr"), s.get("Ri")):
            ax[0].semilogx(s["Pe_sr"], s["E_gp_fraction"], "s", mfc="none", color="C0")
            ax[0].semilogx(s["Pe_sr"], 1 - s["E_gp_fraction"], "s", mfc="none", color="C3")
            ax[1].loglog(s["Pe_sr"], s["Ri"], "s", mfc="none", color=c)
        if _finite(r["Pe"]):
            ax[2].semilogx(r["Pe"], r["M"], "o", color=c, ms=7)
        if _finite(s.get("Pe"), s.get("M")):
            ax[2].semilogx(s["Pe"], s["M"], "s", mfc="none", color=c)
        sc = r.get("continuum_calibrated") or {}
        if _finite(sc.get("Pe"), sc.get("M")):
            ax[2].semilogx(sc["Pe"], sc["M"], "^", mfc="none", color=c, ms=8)
    pts = [float(r["Pe_sr"]) for r in rows if _finite(r["Pe_sr"])]
    cont = [(r.get("continuum") or {}).get("Pe_sr") for r in rows]
    xs = pts + [float(x) for x in cont if x is not None and _finite(x)]
    if xs:
        xg = np.geomspace(min(xs) / 2, max(xs) * 2, 50)
        if fit is not None:
            lo, hi = fit.exponent_ci
            ax[1].loglog(xg, fit.prefactor * xg**fit.exponent, "k-",
                         label=f"DEM fit: exponent {fit.exponent:.2f} [{lo:.2f}, {hi:.2f}]")
        for i, (level, f) in enumerate((by_level or {}).items()):
            style = ("--", "-.", (0, (1, 3)))[i % 3]
            # the points of the level's fit: finite Pe_sr and Ri, as fit_power_law takes
            px = [float(r["Pe_sr"]) for r in rows if _finite(r["Pe_sr"], r["Ri"])
                  and r.get("plate_inertial_number") is not None
                  and float(r["plate_inertial_number"]) == level]
            xl = np.geomspace(min(px), max(px), 20)
            ax[1].loglog(xl, f.prefactor * xl**f.exponent, color="k", ls=style, lw=0.9,
                         label=f"I {level:g} alone: exponent {f.exponent:.2f}")
        ri = [r["Ri"] for r in rows if _finite(r["Pe_sr"], r["Ri"])]
        if ri:
            x0 = float(np.exp(np.mean(np.log(pts))))
            y0 = float(np.exp(np.mean(np.log(ri))))
            ax[1].loglog(xg, y0 * (xg / x0) ** -0.5, "k:", label="paper: slope -1/2")
    pe = [float(v) for r in rows for v in (r["Pe"], (r.get("continuum") or {}).get("Pe"))
          if v is not None and _finite(v)]
    if pe:
        pg = np.geomspace(min(pe) / 3, max(pe) * 3, 100)
        ax[2].semilogx(pg, 4 / pg * np.tanh(pg / 4), "k:", label="(4/Pe) tanh(Pe/4)")
    ax[0].plot([], [], "o", color="C0", label="E_gp/E_me, DEM")
    ax[0].plot([], [], "o", color="C3", label="E_k/E_me, DEM")
    ax[0].plot([], [], "s", mfc="none", color="0.4", label="segen, same parameters")
    ax[0].set(xlabel="Pe_sr", ylabel="share of E_me = E_gp + E_k", ylim=(0, 1),
              title="(a) energy partition")
    ax[1].plot([], [], "s", mfc="none", color="0.4", label="segen, same parameters")
    ax[1].set(xlabel="Pe_sr", ylabel="Ri = E_gp^(s) / E_k", title="(b) Richardson number")
    ax[2].plot([], [], "o", color="0.4", label="DEM")
    ax[2].plot([], [], "s", mfc="none", color="0.4", label="segen, same parameters")
    ax[2].plot([], [], "^", mfc="none", color="0.4", label="segen, measured closures")
    ax[2].set(xlabel="Pe", ylabel="M", ylim=(0, 1.05), title="(c) degree of mixing")
    from matplotlib.ticker import NullFormatter

    for k, a in enumerate(ax):
        if k == 1:  # one entry a run: below the axes, where it hides no point
            a.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
        else:
            a.legend(fontsize=7)
        # the minor labels of a short log axis overlap
        a.xaxis.set_minor_formatter(NullFormatter())
    fig.savefig(figdir / "figure3.png", dpi=110)
    plt.close(fig)
    files["figure3"] = "figures/figure3.png"

    # --- dissipation against height -----------------------------------------------------
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.6), sharey=True, layout="constrained")
    for r, c in zip(rows, colours, strict=True):
        p = r["fields"]["profile"]
        zh = np.asarray(p["z_over_h"])
        td = np.asarray(p["T_D"])
        ax[0].plot(td / max(np.max(np.abs(td)), 1e-300), zh, color=c, label=_label(r))
        cum = p.get("cumulative_over_P_plate")
        if cum is not None:
            ax[1].plot(np.asarray(cum), zh, color=c, label=_label(r))
            fe = r["fields"]
            d = fe.get("D_contacts", math.nan) / fe.get("P_plate", math.nan)
            ax[1].plot([d], [1.0], "*", color=c, ms=10)
            ax[1].plot([fe["top_speed_ratio"]], [1.0], "v", color=c, ms=8)
    ax[0].set(xlabel="T:D / its maximum", ylabel="z / h",
              title="mean-field dissipation density (steady)")
    ax[1].set(xlabel="int_0^z T:D dz / P_plate", title="its integral against the grains'")
    ax[1].plot([], [], "k*", label="D_contacts / P_plate (grains)")
    ax[1].plot([], [], "kv", label="u(h) / u_plate")
    for a in ax:
        a.axhline(1.0, color="0.7", lw=0.8)
        a.legend(fontsize=7)
    fig.savefig(figdir / "dissipation.png", dpi=110)
    plt.close(fig)
    files["dissipation"] = "figures/dissipation.png"

    # --- the phases: Psi_gpd and the energies against strain --------------------------
    from segen.dem.energetics import running_mean

    fig, ax = plt.subplots(1, 2, figsize=(10, 4.2), layout="constrained")
    for r, c in zip(rows, colours, strict=True):
        s = r["series"]
        st = np.asarray(s["strain"])
        gpd = np.asarray(s["Psi_gpd"])
        ax[0].plot(st, running_mean(gpd, max(3, gpd.size // 20)), color=c, label=_label(r))
        ax[1].plot(st, np.asarray(s["E_gp_s"]), color=c, label=f"{_label(r)}: E_gp^(s)")
        if r["phase"]["time"] is not None:
            ax[0].axvline(r["phase"]["time"], color=c, ls="--", lw=0.8)
        if r["phase"].get("last_time") is not None:
            ax[0].axvline(r["phase"]["last_time"], color=c, ls=":", lw=0.8)
        if r["gpe_equilibrium_strain"] is not None:
            ax[1].axvline(r["gpe_equilibrium_strain"], color=c, ls="--", lw=0.8)
        if r["ke_equilibrium_strain"] is not None:
            ax[1].axvline(r["ke_equilibrium_strain"], color=c, ls=":", lw=0.8)
    ax[0].axhline(0.0, color="0.6", lw=0.8)
    ax[0].set(xlabel="strain t u0/h", ylabel="Psi_gpd [W m-2], running mean",
              title="Psi_gpd (measured closures); sign change: first --, last :")
    ax[1].set(xlabel="strain t u0/h", ylabel="E_gp^(s) / (rho Phi g h^2)",
              title="small grains' GPE; dashed: GPE eq., dotted: KE eq.")
    for a in ax:
        a.legend(fontsize=7)
    fig.savefig(figdir / "phases.png", dpi=110)
    plt.close(fig)
    files["phases"] = "figures/phases.png"

    # --- the inertial-number profiles ---------------------------------------------------
    from segen.dem.closures import SEGREGATION_LAW_RANGE

    fig, ax = plt.subplots(figsize=(5.6, 4.6), layout="constrained")
    ax.axvspan(*SEGREGATION_LAW_RANGE, color="0.9", label="range of the segregation law")
    for r, c in zip(rows, colours, strict=True):
        p = r["inertial_number"]
        zz, I = np.asarray(p["z_over_d_l"]), np.asarray(p["I"], dtype=float)
        inside = np.asarray(p["interior"], dtype=bool)
        ax.semilogx(np.where(inside, I, np.nan), zz, "-", color=c, label=_label(r))
        ax.semilogx(np.where(inside, np.nan, I), zz, ":", color=c)
    ax.set(xlabel="I = |du/dz| dbar / sqrt(p/rho)", ylabel="z / d_l",
           title="steady I(z); dotted: within 1 d_l of a boundary")
    ax.legend(fontsize=7)
    fig.savefig(figdir / "inertial_number.png", dpi=110)
    plt.close(fig)
    files["inertial_number"] = "figures/inertial_number.png"

    # --- how far segen's continuum is from the grains -----------------------------------
    have = [r for r in rows if r.get("continuum_distance")]
    if have:
        levels = sorted({float(r["plate_inertial_number"]) for r in have
                         if r.get("plate_inertial_number") is not None})
        fig, ax = plt.subplots(1, 2, figsize=(10, 4.2), layout="constrained")
        groups: list[float | None] = [*levels, None]
        for k, lev in enumerate(groups):
            sel = sorted((r for r in have if (r.get("plate_inertial_number") is None
                                              if lev is None else
                                              r.get("plate_inertial_number") is not None
                                              and float(r["plate_inertial_number"]) == lev)),
                         key=lambda r: r["size_ratio"])
            if not sel:
                continue
            c = f"C{k}"
            name = "no plate I" if lev is None else f"plate I {lev:g}"
            R = [r["size_ratio"] for r in sel]
            for a, key in ((ax[0], "rms_phi_space_time"),
                           (ax[1], "segregation_time_ratio_dem_over_continuum")):
                for which, mk, ls, mfc in (("paper", "s", ":", "none"),
                                           ("measured", "o", "-", c)):
                    got = [r["continuum_distance"][which][key] for r in sel]
                    y = [math.nan if v is None else float(v) for v in got]
                    a.plot(R, y, marker=mk, ls=ls, color=c, mfc=mfc,
                           label=f"{name}, {which} closures")
        ax[1].axhline(1.0, color="0.6", lw=0.8)
        ax[0].set(xlabel="size ratio R", ylabel="RMS of phi_s(z, t), DEM - segen",
                  title="(a) the concentration over the whole record", ylim=(0, None))
        ax[1].set(xlabel="size ratio R", ylabel="segregation time, DEM / segen",
                  title="(b) the pace: below 1 the grains segregate faster", ylim=(0, None))
        for a in ax:
            a.legend(fontsize=7)
        fig.savefig(figdir / "continuum_distance.png", dpi=110)
        plt.close(fig)
        files["continuum_distance"] = "figures/continuum_distance.png"
    return files
