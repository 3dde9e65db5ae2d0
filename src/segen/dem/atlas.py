"""``segen dem-atlas``: the paper's energetics across the recorded DEM runs, one report.

Reads every run folder given (or found one level below a folder given) that holds the
files the analysis needs (:data:`NEEDED`: ``run.json``, ``energy.txt`` and the
coarse-grained ``fields.nc``; ``plate.txt`` and ``compare.json`` of ``segen
dem-compare`` are used where present), computes for each the grains' budgets, the
budgets of the fields and the paper's numbers (:mod:`segen.dem.energetics`), runs
segen's shear cell at the same parameters (or reads the ``continuum_paper.nc`` that
``segen dem-compare`` left beside the fields), and writes ``atlas.json``,
``report.md``, ``report.html`` and the figures (:mod:`segen.dem.atlas_plots`) into
the output folder. Folders that lack a needed file are listed in the report with the
missing names.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from segen.core.errors import InputError

__all__ = ["NEEDED", "LEVEL_SETTINGS", "find_runs", "analyse_run", "in_report_order",
           "fits_by_level", "atlas_report"]

log = logging.getLogger(__name__)

#: The files a run folder needs for the atlas.
NEEDED = ("run.json", "energy.txt", "fields.nc")


def find_runs(paths: Sequence[str | Path]) -> tuple[list[Path], dict[str, list[str]]]:
    """Run folders with every :data:`NEEDED` file, and the others with what they lack.

    A path holding ``run.json`` is a run folder; otherwise its sub-folders that hold a
    ``run.json`` are taken (sorted by name).

    Raises
    ------
    InputError
        A path that is not a folder.
    """
    runs: list[Path] = []
    skipped: dict[str, list[str]] = {}
    for p in map(Path, paths):
        if not p.is_dir():
            raise InputError(f"{str(p)!r} is not a folder")
        cands = [p] if (p / "run.json").exists() else sorted(
            d for d in p.iterdir() if d.is_dir() and (d / "run.json").exists())
        for d in cands:
            missing = [f for f in NEEDED if not (d / f).exists()]
            if missing:
                skipped[d.resolve().name] = missing
            else:
                runs.append(d)
    return runs, skipped


def in_report_order(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The analysed runs in the order of the report: by size ratio, then plate I.

    Folder names do not sort that way (``atlas_r2.5_i0.1`` comes before
    ``atlas_r2_i0.1``); a run without a plate inertial number (its plate velocity given
    instead) comes after those with one, and the name breaks a tie.

    Parameters
    ----------
    rows : sequence of mapping
        :func:`analyse_run` results (``size_ratio`` [1], ``plate_inertial_number`` [1]
        or None, ``name``).
    """
    def key(r: Mapping[str, Any]) -> tuple[float, bool, float, str]:
        level = r.get("plate_inertial_number")
        return (float(r["size_ratio"]), level is None,
                0.0 if level is None else float(level), str(r["name"]))

    return sorted(rows, key=key)


def _closures(folder: Path, ds: Any, start: float) -> tuple[dict[str, float], str]:
    """Measured ``cA``, ``cB``, ``cE``: from ``compare.json`` if there, else measured."""
    f = folder / "compare.json"
    if f.exists():
        c = json.loads(f.read_text())["closures"]
        return {k: float(c[k]["value"]) for k in ("cA", "cB", "cE")}, "compare.json"
    from segen.dem.closures import measure_closures

    m = measure_closures(ds, start=start)
    return {"cA": m.cA.value, "cB": m.cB.value, "cE": m.cE.value}, "measured here"


def _species_gpe(folder: Path) -> dict[str, Any] | None:
    """The small grains' GPE budget tests of ``segen dem-compare`` (``compare.json``)."""
    from segen.dem.energetics import CLOSES_WITHIN

    f = folder / "compare.json"
    if not f.exists():
        return None
    dem = json.loads(f.read_text())["dem"]
    out = {}
    for key, name in (("budget_closure", "fields"),
                      ("budget_closure_relative", "fields_relative"),
                      ("budget_closure_relative_particles", "particles_relative")):
        b = dem.get(key)
        if b:
            t = b.get("t_value")
            out[name] = {**b, "closes": bool(t is not None and math.isfinite(t)
                                             and abs(t) <= CLOSES_WITHIN)}
    return out


#: What :func:`continuum_distance` keeps of each continuum run of ``segen dem-compare``:
#: the RMS differences from the grains (steady u/u0, steady phi_s, phi_s(z, t) over the
#: record, (z_l - z_s)/h over the record, E_gp over rho Phi_b g h^2) and the ratio of
#: the segregation times (strain to 1 - 1/e of the separation's change), DEM / segen.
DISTANCES = ("rms_u", "rms_phi_steady", "rms_phi_space_time", "rms_separation", "rms_E_gp",
             "segregation_time_ratio_dem_over_continuum")


def continuum_distance(folder: str | Path) -> dict[str, dict[str, float | None]] | None:
    """How far segen's continuum runs are from the grains of one run folder.

    Read from ``compare.json`` (``segen dem-compare``), which holds them for segen with
    the paper's closures and with the closures measured from the run.

    Returns
    -------
    dict or None
        ``{"paper": {...}, "measured": {...}}``, each with the entries of
        :data:`DISTANCES` [1] (None where not finite or not computed); None without
        ``compare.json``.
    """
    f = Path(folder) / "compare.json"
    if not f.exists():
        return None
    cont = json.loads(f.read_text()).get("continuum", {})
    out: dict[str, dict[str, float | None]] = {}
    for key, name in (("paper closures", "paper"), ("calibrated closures", "measured")):
        c = cont.get(key) or {}
        out[name] = {k: (float(c[k]) if isinstance(c.get(k), (int, float))
                         and math.isfinite(c[k]) else None) for k in DISTANCES}
    return out


def _continuum(folder: Path, cell: Any, n_cells: int, which: str = "paper"
               ) -> dict[str, Any] | None:
    """segen's summary at the DEM cell's parameters.

    ``which="paper"``: the paper's closures, from ``continuum_paper.nc`` or run here;
    ``"calibrated"``: the closures measured by ``segen dem-compare``, only from its
    ``continuum_calibrated.nc`` (None without it).
    """
    from segen.core.io import load
    from segen.dem.compare import _continuum as run_continuum
    from segen.dem.compare import continuum_parameters

    f = folder / f"continuum_{which}.nc"
    if f.exists():
        ds = load(f)
        source = f"{f.name} (segen dem-compare)"
    elif which == "paper":
        log.info("%s: continuum run at the same parameters", folder.name)
        ds = run_continuum(continuum_parameters(cell), n_cells, 600.0)
        source = f"segen run, {n_cells} cells"
    else:
        return None
    s = json.loads(ds.attrs["summary"])
    keep = ("status", "Ri", "Pe_sr", "Pe", "Sc", "M", "E_gp", "E_k", "E_gp_fraction",
            "phase_time", "ke_equilibrium_time", "gpe_equilibrium_time")
    return {**{k: s.get(k) for k in keep}, "source": source}


def analyse_run(folder: str | Path, *, start: float = 0.5, n_cells: int = 100,
                continuum: bool = True) -> dict[str, Any]:
    """Everything the atlas reports for one run folder (:mod:`segen.dem.energetics`)."""
    from segen.core.io import load
    from segen.dem.closures import inertial_number_profile
    from segen.dem.coarse import read_run_info
    from segen.dem.compare import dem_cell, read_plate
    from segen.dem.energetics import field_energetics, grain_budgets, paper_numbers
    from segen.dem.run import read_table

    folder = Path(folder)
    run = read_run_info(folder / "run.json")
    try:
        table = read_table(folder / "energy.txt")
    except (OSError, ValueError) as e:
        raise InputError(f"{folder / 'energy.txt'}: {e}") from None
    plate = read_plate(folder / "plate.txt") if (folder / "plate.txt").exists() else None
    ds = load(folder / "fields.nc")
    if "p" not in ds or "T_xz" not in ds:
        raise InputError(f"{folder / 'fields.nc'}: no stress fields (p, T_xz)")
    cell = dem_cell(ds, run, plate, start=start)
    closures, closures_from = _closures(folder, ds, start)
    cfg = run.get("config", {})
    out: dict[str, Any] = {
        "name": folder.resolve().name,
        "size_ratio": float(run["size_ratio"]),
        "plate_inertial_number": cfg.get("inertial_number"),
        "pressure_over_weight": run.get("pressure_over_weight"),
        "polydispersity": cfg.get("polydispersity"),
        "restitution": run.get("contact", {}).get("restitution"),
        "depth_d_l": cell.depth / cell.d_l, "slip": cell.slip,
        "closures": closures, "closures_from": closures_from,
        "budgets": grain_budgets(table),
        "budgets_second_half": grain_budgets(table, start=0.5),
        "species_gpe": _species_gpe(folder),
        "continuum_distance": continuum_distance(folder),
        "inertial_number": _strict(inertial_number_profile(ds, start=start)),
        "fields": field_energetics(ds, run, table, cell, start=start),
        **paper_numbers(ds, cell, closures, table, run, start=start),
    }
    out["continuum"] = _continuum(folder, cell, n_cells) if continuum else None
    out["continuum_calibrated"] = (_continuum(folder, cell, n_cells, "calibrated")
                                   if continuum else None)
    return out


#: What a shear level's runs must share besides the plate inertial number, so that
#: within a level they differ in the size ratio only.
LEVEL_SETTINGS = ("pressure_over_weight", "polydispersity", "restitution")


def fits_by_level(rows: Sequence[Mapping[str, Any]]) -> dict[float, Any]:
    """The fit of Ri against Pe_sr (:func:`segen.dem.energetics.fit_power_law`) over the
    runs of each plate inertial number.

    A level is fitted when at least 3 of its runs have a finite, positive Ri and Pe_sr
    and all its runs share the settings of :data:`LEVEL_SETTINGS` (P0/W, the
    polydispersity, the restitution), so that they differ in the size ratio only.

    Returns
    -------
    dict
        Plate I [1] (ascending) to its :class:`segen.dem.energetics.PowerLawFit`.
    """
    from segen.dem.energetics import fit_power_law

    groups: dict[float, list[Mapping[str, Any]]] = {}
    for r in rows:
        level = r.get("plate_inertial_number")
        if level is not None:
            groups.setdefault(float(level), []).append(r)
    out = {}
    for level in sorted(groups):
        runs = groups[level]
        # to 9 digits: P0/W is a ratio computed from the run (20 or 19.999999999999996)
        if len({tuple(float(f"{v:.9g}") if isinstance(v, float) else v
                      for v in (r.get(k) for k in LEVEL_SETTINGS)) for r in runs}) > 1:
            continue
        f = fit_power_law([r["Pe_sr"] for r in runs], [r["Ri"] for r in runs])
        if f is not None:
            out[level] = f
    return out


def _f(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:{spec}}"


def _phase(p: Mapping[str, Any]) -> str:
    """First .. last + to - crossing of Psi_gpd's running mean."""
    a, b = p.get("time"), p.get("last_time")
    if a is None:
        return "none"
    return _f(a) if b is None or abs(b - a) <= 1e-9 * max(abs(a), 1.0) else \
        f"{_f(a)} .. {_f(b)}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in rows)]


def _inertial_section(rows: list[dict[str, Any]], figs: Mapping[str, str]) -> list[str]:
    """The runs' steady inertial-number profiles beside the segregation law's range."""
    from segen.dem.closures import SEGREGATION_LAW_RANGE

    lo, hi = SEGREGATION_LAW_RANGE
    lines = ["", "## Where the runs sit in the inertial number", "",
             "The local I = |du/dz| dbar / sqrt(p/rho) of the steady window's mean fields "
             "(second half of the record), over the interior (the nodes at least 1 d_l "
             "from the wall and from the layer's top); the segregation law the paper uses "
             f"was found to hold in DEM for {lo:g} < I < {hi:g} (Zhao et al. 2025). Plate "
             "I: the configuration's, (u0/h) dbar / sqrt(P0/rho).", ""]
    body = []
    for r in rows:
        p = r["inertial_number"]
        body.append([r["name"], _f(r["plate_inertial_number"]), _f(p["lowest"]),
                     _f(p["min"]), _f(p["median"]), _f(p["max"]),
                     _f(p["share_in_law_range"], ".0%")])
    lines += _table(["run", "plate I", "I, lowest interior node", "interior I min",
                     "median", "max", f"interior share in {lo:g}-{hi:g}"], body)
    inside = [r["name"] for r in rows if r["inertial_number"]["share_in_law_range"] == 1.0]
    lines += ["", f"The whole interior lies in {lo:g}-{hi:g} in {len(inside)} of "
              f"{len(rows)} run(s)" + (f" ({', '.join(inside)})" if inside else "") + "."]
    if "inertial_number" in figs:
        lines += ["", f"![inertial number]({figs['inertial_number']})"]
    return lines


def _pair(d: Mapping[str, Any], key: str) -> str:
    """``paper; measured`` of one entry of :func:`continuum_distance`."""
    return f"{_f(d['paper'][key])}; {_f(d['measured'][key])}"


def _range(values: Sequence[float | None]) -> str:
    """``lo-hi`` of the values that are not None (one value once; ``n/a`` for none)."""
    v = [x for x in values if x is not None]
    if not v:
        return "n/a"
    lo, hi = f"{min(v):.3g}", f"{max(v):.3g}"
    return lo if lo == hi else f"{lo}-{hi}"


def _distance_section(rows: list[dict[str, Any]],
                      figs: Mapping[str, str] | None = None) -> list[str]:
    """How far segen's continuum is from the grains, with either set of closures."""
    have = [r for r in rows if r.get("continuum_distance")]
    lines = ["", "## How far segen's continuum is from the grains", "",
             "RMS differences between each run's coarse-grained fields and segen's "
             "continuum shear cell at the same parameters (`segen dem-compare`, its "
             "`compare.json`), with the paper's closures and with the closures measured "
             "from the run (mu(I), cA, cB, and cE as `segen dem-compare` measured or held "
             "it): steady u/u0 and phi_s over "
             "the layer, phi_s(z, t) and the separation (z_l - z_s)/h over the whole "
             "record, E_gp over rho Phi_b g h^2; and the ratio of the segregation times "
             "(strain to 1 - 1/e of the separation's change), DEM / segen: below 1 the "
             "grains segregate faster than the continuum. Each cell: paper; measured.", ""]
    if not have:
        return lines + ["No run has `compare.json`."]
    body = [[r["name"], *(_pair(r["continuum_distance"], k) for k in DISTANCES)]
            for r in have]
    lines += _table(["run", "u/u0 steady", "phi_s steady", "phi_s(z, t)",
                     "(z_l - z_s)/h", "E_gp", "segregation time DEM / segen"], body)
    d = [r["continuum_distance"] for r in have]
    st = "rms_phi_space_time"
    both = [x for x in d if x["paper"][st] is not None and x["measured"][st] is not None]
    better = [x for x in both if x["measured"][st] < x["paper"][st]]
    ratio = "segregation_time_ratio_dem_over_continuum"
    lines += ["", f"phi_s(z, t) over the record: RMS {_range([x['paper'][st] for x in d])} "
              f"with the paper's closures, {_range([x['measured'][st] for x in d])} with the "
              f"measured ones, which bring it closer in {len(better)} of {len(both)} "
              "run(s) with both. "
              f"Steady u/u0: {_range([x['paper']['rms_u'] for x in d])} and "
              f"{_range([x['measured']['rms_u'] for x in d])}. Segregation time DEM / segen: "
              f"{_range([x['paper'][ratio] for x in d])} with the paper's closures, "
              f"{_range([x['measured'][ratio] for x in d])} with the measured ones."]
    if figs and "continuum_distance" in figs:
        lines += ["", f"![continuum against the grains]({figs['continuum_distance']})"]
    return lines


def _report(rows: list[dict[str, Any]], skipped: Mapping[str, list[str]],
            fit: Any, verdict: list[dict[str, str]], figs: Mapping[str, str],
            by_level: Mapping[float, Any]) -> str:
    lines = ["# The paper's energetics from the particles: the DEM atlas", "",
             f"{len(rows)} run(s) with {', '.join(NEEDED)}"
             + ("; left out (missing files): "
                + "; ".join(f"{k} ({', '.join(v)})" for k, v in sorted(skipped.items()))
                if skipped else "") + ".", ""]
    lines += ["## The grains' budgets", "",
              "Residual of each budget summed over the intervals of `energy.txt` (the whole "
              "shear), with its standard error (variance and lag-1 autocovariance of the "
              "interval residuals, as the GPE test of `segen dem-compare`); it closes when "
              "the residual is at most 3 standard errors. KE: dE_k/dt = P_plate + P_gravity "
              "+ P_wall - D_contacts - dU_el/dt; GPE (all grains): dE_gp/dt = -P_gravity; "
              "the small grains' GPE relative to phibar times the mixture's, on the grains "
              "(`compare.json`). Energies in rho g d_l^4 (whole cell).", ""]
    body = []
    for r in rows:
        k, g = r["budgets"]["ke"], r["budgets"]["gpe"]
        k2 = r["budgets_second_half"]["ke"]
        sp = (r["species_gpe"] or {}).get("particles_relative")
        body.append([r["name"], f"{k['residual']:.3g} +- {k['standard_error']:.3g}",
                     _f(k["t_value"], ".2f"), _f(k["relative"], ".1e"),
                     _f(k2["t_value"], ".2f"),
                     f"{g['residual']:.3g} +- {g['standard_error']:.3g}",
                     _f(g["t_value"], ".2f"),
                     _f(sp["t_value"], ".2f") if sp else "n/a",
                     "yes" if k["closes"] and g["closes"] and (sp is None or sp["closes"])
                     else "NO"])
    lines += _table(["run", "KE residual", "KE t", "KE residual / work in",
                     "KE t (2nd half)", "GPE residual", "GPE t", "small-grain GPE t",
                     "all close"], body)
    lines += ["", "## The budgets of the coarse-grained fields beside the grains'", "",
              "Steady window means per unit area [W m-2]: the grains' plate work P_plate "
              "and contact dissipation D_contacts (`energy.txt`), and `segen.budget` of the "
              "mixture on the fields: Psi_mu = int T:D dz over the grid and over the layer "
              "(0 to h), Sigma_k (its boundary term at the ends of the grid, where the "
              "kernel-smoothed stress of the plate contacts is cut: not the plate work). "
              "The mean-field T:D (T: contact and kinetic stress) is what the mean flow "
              "loses to the velocity fluctuations, which the contacts then dissipate (in a "
              "steady state the same power, moved in height by the fluctuations' own "
              "flux); P_plate (1 - u(h)/u_plate) is done on the slip of the grains under "
              "the plate, which no field of the layer resolves; what is left, D_contacts "
              "- Psi_mu - slip, is what the mean field misses besides (the plate's and "
              "wall's halves of their contacts' stress, absent from the dump, and the "
              "kernel's smoothing, both within about one d_l of the boundaries, where "
              "T:D is largest under the plate; and u(h) taken as the speed under the "
              "plate). E_k mean flow / E_k: the share of the grains' kinetic energy in "
              "the mean flow (the rest is fluctuation and rotation).", ""]
    body = []
    for r in rows:
        fe = r["fields"]
        body.append([r["name"], _f(fe.get("P_plate")), _f(fe.get("D_contacts")),
                     _f(fe["Psi_mu"]), _f(fe["Psi_mu_layer"]), _f(fe["Sigma_k"]),
                     _f(fe.get("Psi_mu_over_D_contacts"), ".1%"),
                     _f(fe["top_speed_ratio"], ".1%"), _f(fe.get("slip_power")),
                     _f(fe.get("unexplained_fraction"), ".1%"),
                     _f(fe.get("E_k_mean_flow_over_E_k"), ".1%")])
    lines += _table(["run", "P_plate", "D_contacts", "Psi_mu", "Psi_mu (0..h)", "Sigma_k",
                     "Psi_mu / D_contacts", "u(h) / u_plate", "slip power",
                     "unexplained / D_contacts", "E_k mean flow / E_k"], body)
    if "dissipation" in figs:
        lines += ["", f"![dissipation against height]({figs['dissipation']})"]
    lines += ["", "## The paper's numbers from the particles", "",
              "Steady window (second half of the fields' record); energies over rho Phi_b "
              "g h^2 with z from the bottom of the fields and u from the fixed wall; E_k "
              "the mean-flow KE of the mixture (the paper's E_k^(s)); Pe with the measured "
              "cA, cB, cE at P0; Sc = nu_g / D with nu_g = T_xz/(rho Phi gammadot) and the "
              "measured diffusivity (layer means); Sc_ref, Pe_sr_ref: the reference-state "
              "forms of docs/model.md (tau at the plate over rho Phi_b u0/h, D0 = cA "
              "(u0/h) dbar^2). Times in strain t u0/h. segen: the continuum shear cell at "
              "the same h, u0, P0, R, phibar, Phi_b with the paper's closures, and with "
              "the closures measured from the run (`segen dem-compare`'s calibrated run, "
              "where present: the same Pe as the DEM's, the test of M set by Pe).", ""]
    body = []
    for r in rows:
        c = r.get("continuum") or {}
        cc = r.get("continuum_calibrated") or {}
        body.append([r["name"], _f(r["E_gp_s"]), _f(r["E_gp_l"]), _f(r["E_k"]),
                     _f(r["E_k_s"]), _f(r["Ri"]), _f(r["E_gp_fraction"]), _f(r["M"]),
                     _f(r["Pe"]), _f(r["Sc"]), _f(r["Pe_sr"]), _f(r["Pe_sr_reference"]),
                     _phase(r["phase"]), _f(r["ke_equilibrium_strain"]),
                     _f(r["gpe_equilibrium_strain"]), _f(r["strain_of_record"], ".4g"),
                     _f(c.get("Ri")), _f(c.get("Pe_sr")), _f(c.get("M")),
                     _f(cc.get("Pe")), _f(cc.get("M"))])
    lines += _table(["run", "E_gp^(s)", "E_gp^(l)", "E_k", "E_k^(s)", "Ri", "E_gp/E_me",
                     "M", "Pe", "Sc", "Pe_sr", "Pe_sr_ref",
                     "Psi_gpd sign change (first .. last)",
                     "KE eq.", "GPE eq.", "record", "segen Ri", "segen Pe_sr", "segen M",
                     "segen Pe (measured closures)", "segen M (measured closures)"],
                    body)
    if "phases" in figs:
        lines += ["", f"![phases]({figs['phases']})"]
    lines += _distance_section(rows, figs)
    lines += _inertial_section(rows, figs)
    lines += ["", "## The paper's Figure 3 with DEM points", ""]
    if fit is None:
        lines.append(f"The fit of Ri against Pe_sr on the DEM points is not possible with "
                     f"{len(rows)} run(s): a 95 % interval needs at least 3.")
    else:
        lo, hi = fit.exponent_ci
        lines.append(f"Ri = {fit.prefactor:.3g} Pe_sr^{fit.exponent:.3g} on the {fit.n} DEM "
                     f"points, exponent 95 % interval [{lo:.3g}, {hi:.3g}] (the paper: "
                     f"-1/2), R^2 {fit.r_squared:.2f}.")
    for level, f in by_level.items():
        lo, hi = f.exponent_ci
        lines.append(f"At plate I = {level:g} alone: Ri = {f.prefactor:.3g} "
                     f"Pe_sr^{f.exponent:.3g} on {f.n} points, exponent 95 % interval "
                     f"[{lo:.3g}, {hi:.3g}].")
    if by_level:
        lines.append("(A level is fitted when its runs share P0/W, the polydispersity "
                     "and the restitution: within it they differ in the size ratio only; "
                     "across the levels, in the shear. A fit over both mixes the two.)")
    if "figure3" in figs:
        lines += ["", f"![Figure 3]({figs['figure3']})"]
    lines += ["", "## The paper's claims", ""]
    lines += _table(["claim", "verdict", "what the DEM runs show"],
                    [[v["claim"], v["verdict"], v["evidence"]] for v in verdict])
    return "\n".join(lines) + "\n"


def _strict(profile: dict[str, Any]) -> dict[str, Any]:
    """A profile with its arrays as lists and None for every non-finite number (the
    statistics of an empty interior included): strict JSON."""
    import numpy as np

    def finite(x: Any) -> Any:
        return None if isinstance(x, float) and not math.isfinite(x) else x

    return {k: ([finite(x) for x in v.tolist()] if isinstance(v, np.ndarray)
                else finite(v)) for k, v in profile.items()}


def _plain(o: Any) -> Any:
    import numpy as np

    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def atlas_report(paths: Sequence[str | Path], out: str | Path, *, start: float = 0.5,
                 n_cells: int = 100, continuum: bool = True) -> dict[str, Any]:
    """Analyse every complete run folder of ``paths`` and write the atlas report.

    Parameters
    ----------
    paths : sequence of path
        Run folders, or folders of run folders (:func:`find_runs`).
    out : path
        Output folder: ``atlas.json``, ``report.md``, ``report.html``, ``figures/``.
    start : float
        Fraction of each record before its steady window [1].
    n_cells : int
        Cells of the continuum runs made here.
    continuum : bool
        Run (or read) segen's continuum counterpart of each run.

    Returns
    -------
    dict
        The content of ``atlas.json``.

    Raises
    ------
    InputError
        A path that is not a folder, no run folder with the needed files, or an output
        that exists and is not a folder; checked before anything is written.
    """
    from segen.core.io import atomic_write_text
    from segen.core.markdown import markdown_to_html
    from segen.dem.atlas_plots import atlas_figures
    from segen.dem.energetics import fit_power_law, verdicts

    out = Path(out)
    runs, skipped = find_runs(paths)
    if out.exists() and not out.is_dir():
        raise InputError(f"output {str(out)!r} exists and is not a folder")
    if not runs:
        raise InputError("no run folder with " + ", ".join(NEEDED) + " in "
                         + ", ".join(map(str, paths))
                         + (f" (incomplete: {', '.join(sorted(skipped))})" if skipped else ""))
    rows = []
    for d in runs:
        log.info("%s", d.name)
        rows.append(analyse_run(d, start=start, n_cells=n_cells, continuum=continuum))
    rows = [dict(r) for r in in_report_order(rows)]
    fit = fit_power_law([r["Pe_sr"] for r in rows], [r["Ri"] for r in rows])
    by_level = fits_by_level(rows)
    cont = [r["continuum_calibrated"] or {} for r in rows]
    verdict = verdicts(rows, cont)
    out.mkdir(parents=True, exist_ok=True)
    figs = atlas_figures(out, rows, fit, by_level)
    result = {"runs": [{k: v for k, v in r.items() if k != "series"} for r in rows],
              "skipped": skipped, "fit_Ri_vs_Pe_sr": fit.as_dict() if fit else None,
              "fit_Ri_vs_Pe_sr_by_level": {str(k): v.as_dict() for k, v in by_level.items()},
              "verdicts": verdict, "start": start}
    text = _report(rows, skipped, fit, verdict, figs, by_level)
    atomic_write_text(out / "report.md", text)
    atomic_write_text(out / "report.html", markdown_to_html(text, "DEM atlas: energetics"))
    atomic_write_text(out / "atlas.json", json.dumps(result, indent=1, default=_plain))
    return result
