"""The closures measured from the grains against the closures that fit phi(z, t).

    python validation/dem/atlas_closures.py validation/dem -o validation/dem/atlas_closures
        [--cells 40] [-q]

For every atlas run folder (``atlas_*`` with ``fields.nc``, ``run.json`` and the
``compare.json`` of ``segen dem-compare``), the paper's segregation law
(``trewhela2021``, ``cE`` held at the paper's) and diffusivity law (``D = cA |gammadot|
dbar^2``) are fitted to the run's phi_s(z, t) by ``segen calibrate``'s least squares
(:func:`segen.calibrate.fit.calibrate`: ``cB`` and ``cA``, 95 % intervals), once with the
paper's mu(I) and once with the mu(I) measured from the run. Every set of constants is
scored on the same data by :func:`segen.calibrate.selection.score` (one solve): the
paper's closures, the measured ones (``compare.json``: ``cA`` from the grains'
displacement variance, ``cB`` from the segregation flux, mu(I) from the stress and
shear rate) and the two fits. Then, for each shear level, one set of constants fitted
to all its size ratios at once (:func:`joint_by_level`: ``cB``, ``cA``, and ``cB``,
``cE``, ``cA``). Writes ``table.md``, ``table.json`` and ``closures.png``. Works from
the committed fields: no LAMMPS.

The question it answers: is the continuum model's form able to follow the grains'
phi_s(z, t) at all, and if so, how far are the constants measured directly from the
grains from those that make it do so?
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

FAMILY = "trewhela2021"


def _measured(folder: Path) -> tuple[dict[str, float], dict[str, float]]:
    """``cA``, ``cB``, ``cE`` and ``mu1``, ``mu2``, ``I0`` of ``compare.json``.

    Refused (:class:`~segen.core.errors.InputError`) where ``segen dem-compare`` could not
    run a continuum with them either: not finite, ``cA <= 0``, ``cB < 0`` or not
    ``mu2 > mu1 > 0``.
    """
    from segen.core.errors import InputError

    c = json.loads((folder / "compare.json").read_text())["closures"]
    closures = {k: float(c[k]["value"]) for k in ("cA", "cB", "cE")}
    friction = {"mu1": float(c["mu1"]["value"]), "mu2": float(c["mu2"]["value"]),
                "I0": float(c["I0"])}
    values = [*closures.values(), *friction.values()]
    if not (all(math.isfinite(v) for v in values) and closures["cA"] > 0
            and closures["cB"] >= 0 and friction["mu2"] > friction["mu1"] > 0):
        raise InputError(f"{folder.name}: the measured closures of compare.json are not "
                         "usable for a continuum run (" + ", ".join(
                             f"{k} {v:.3g}" for k, v in (closures | friction).items()) + ")")
    return closures, friction


def _measured_intervals(folder: Path) -> dict[str, list[float | None]]:
    """The 95 % intervals ``[low, high]`` of the measured ``cA`` and ``cB``."""
    c = json.loads((folder / "compare.json").read_text())["closures"]
    return {k: [c[k].get("low"), c[k].get("high")] for k in ("cA", "cB")}


def _runs(folder: Path, n_cells: int) -> tuple[Any, Any]:
    """The run's :class:`~segen.calibrate.selection.RunData`, with the paper's mu(I) and
    with the mu(I) measured from the run (``compare.json``)."""
    from segen.calibrate.selection import run_data

    run = run_data(folder, n_cells=n_cells)
    _, friction = _measured(folder)
    base = run.record.parameters
    measured_rheology = replace(base.rheology, **friction)
    return run, replace(run, record=replace(
        run.record, parameters=replace(base, rheology=measured_rheology)))


def _scored(run: Any, const: dict[str, float], dem_strain: float) -> dict[str, Any]:
    """:func:`segen.calibrate.selection.score` of ``const`` on ``run``, as a mapping."""
    from segen.calibrate.selection import score

    s = score(run, FAMILY, const)
    return {**const, "rms": s.rms, "rms_layer": s.rms_layer, "rms_wall": s.rms_wall,
            "M": s.M, "segregation_strain": s.segregation_strain,
            "segregation_time_dem_over_model": dem_strain / s.segregation_strain
            if s.segregation_strain and math.isfinite(s.segregation_strain) else None}


def analyse(folder: Path, n_cells: int, progress: Any = None) -> dict[str, Any]:
    """The fits and scores of one atlas run (see the module docstring)."""
    from segen.calibrate.fit import calibrate
    from segen.calibrate.selection import dem_score
    from segen.laws.parameters import Closures

    run, run_mu = _runs(folder, n_cells)
    closures, friction = _measured(folder)
    paper = Closures()
    base = run.record.parameters
    dem = dem_score(run)
    info = json.loads((folder / "run.json").read_text())
    out: dict[str, Any] = {"name": folder.name,
                           "size_ratio": float(base.material.size_ratio),
                           "plate_inertial_number": info.get("config", {}).get(
                               "inertial_number"),
                           "dem_segregation_strain": dem.segregation_strain,
                           "measured": {**closures, **friction},
                           "measured_interval": _measured_intervals(folder)}
    fits = {}
    for key, r in (("fit, paper mu(I)", run), ("fit, measured mu(I)", run_mu)):
        cal = calibrate(r.record, FAMILY, ("cB", "cA"), progress=progress)
        fits[key] = (r, {"cB": cal.values["cB"], "cA": cal.values["cA"]}, cal)
    sets = {
        "paper": (run, {"cB": paper.cB, "cA": paper.cA}),
        "measured": (run_mu, {"cB": closures["cB"], "cA": closures["cA"]}),
        **{k: (r, c) for k, (r, c, _) in fits.items()},
    }
    out["scores"] = {key: _scored(r, const, dem.segregation_strain)
                     for key, (r, const) in sets.items()}
    out["fits"] = {k: {c: {"value": cal.values[c], "low": cal.low[c], "high": cal.high[c]}
                       for c in ("cB", "cA")} | {"rms": cal.rms, "status": cal.status,
                                                  "n_solves": cal.n_solves}
                   for k, (_, _, cal) in fits.items()}
    return out


#: The constants of each joint fit over a shear level's runs.
JOINT_FITS = (("cB", "cA"), ("cB", "cE", "cA"))


def joint_by_level(folders: list[Path], rows: list[dict[str, Any]], n_cells: int
                   ) -> list[dict[str, Any]]:
    """One set of constants for all the size ratios of a shear level.

    For each plate inertial number with at least two runs, the constants of
    :data:`JOINT_FITS` fitted to all its runs at once
    (:func:`segen.calibrate.selection.fit_joint`, the mu(I) measured from each run), and
    each run scored with them: does the law's dependence on R, ``S(R) = (R - 1) + cE
    (R - 1)^2``, carry the grains from one size ratio to the next? The fit's bounds are
    those of ``segen calibrate`` (1e-6 to 1e4): a constant at 1e-6 is at its bound.
    """
    from segen.calibrate.selection import fit_joint

    by_level: dict[Any, list[int]] = {}
    for k, r in enumerate(rows):
        by_level.setdefault(r["plate_inertial_number"], []).append(k)
    out = []
    for level, idx in sorted(by_level.items(), key=lambda kv: str(kv[0])):
        if len(idx) < 2:
            continue
        runs = [_runs(folders[k], n_cells)[1] for k in idx]
        for fit in JOINT_FITS:
            values, _, n_solves = fit_joint([r.record for r in runs], FAMILY, fit)
            out.append({
                "plate_inertial_number": level, "fitted": list(fit), "values": values,
                "n_solves": n_solves,
                "runs": {rows[k]["name"]: _scored(r, values, rows[k]["dem_segregation_strain"])
                         for k, r in zip(idx, runs, strict=True)}})
    return out


def _g(v: Any, spec: str = ".3g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        f"{v:{spec}}"


def markdown(rows: list[dict[str, Any]], n_cells: int,
             levels: list[dict[str, Any]] | None = None) -> str:
    """The table of :func:`analyse` over the runs, and what it shows; the joint fits of
    :func:`joint_by_level` after it, where given."""
    keys = ("paper", "measured", "fit, paper mu(I)", "fit, measured mu(I)")
    lines = [
        "# The closures measured from the grains against those that fit phi_s(z, t)", "",
        f"`validation/dem/atlas_closures.py`: segen's shear cell ({n_cells} cells, "
        "rtol 1e-8, graded start) with the paper's segregation law (`trewhela2021`, cE "
        "held at the paper's 2.0957) and D = cA |gammadot| dbar^2, against each atlas "
        "run's coarse-grained phi_s(z, t) between 1 d_l from the wall and 1 d_l from the "
        "top. Four sets of (cB, cA): the paper's; those measured from the grains "
        "(`compare.json` of `segen dem-compare`, with the measured mu(I)); and the "
        "least-squares fits of `segen calibrate` with the paper's and with the measured "
        "mu(I) (95 % intervals: Gauss-Newton, inflated for residuals correlated in time). "
        "RMS: of phi_s over the fitted nodes and times; layer: over every node, the "
        "bottom d_l included; wall: the bottom d_l alone (the fits minimise the "
        "residual weighted by its estimated scatter, not this plain RMS). Segregation "
        "time: the strain to 1 - 1/e of the separation's change, DEM / model.", ""]
    head = ["run", "R"]
    for k in keys:
        head += [f"cB ({k})", f"cA ({k})", f"RMS ({k})"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["name"], _g(r["size_ratio"])]
        for k in keys:
            s = r["scores"][k]
            if k.startswith("fit"):
                f = r["fits"][k]
                cells += [f"{_g(f['cB']['value'])} [{_g(f['cB']['low'])}, "
                          f"{_g(f['cB']['high'])}]",
                          f"{_g(f['cA']['value'])} [{_g(f['cA']['low'])}, "
                          f"{_g(f['cA']['high'])}]", _g(s["rms"])]
            else:
                cells += [_g(s["cB"]), _g(s["cA"]), _g(s["rms"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| run | " + " | ".join(f"RMS layer; wall; segregation time ({k})"
                                           for k in keys) + " |",
              "|" + "---|" * (1 + len(keys))]
    for r in rows:
        cells = [r["name"]]
        for k in keys:
            s = r["scores"][k]
            cells.append(f"{_g(s['rms_layer'])}; {_g(s['rms_wall'])}; "
                         f"{_g(s['segregation_time_dem_over_model'])}")
        lines.append("| " + " | ".join(cells) + " |")

    def span(v: list[float], spec: str) -> str:
        if not v:
            return "n/a"
        lo, hi = f"{min(v):{spec}}", f"{max(v):{spec}}"
        return lo if lo == hi else f"{lo}-{hi}"

    def rng(key: str, what: str) -> str:
        return span([r["scores"][key][what] for r in rows
                     if r["scores"][key][what] is not None], ".3g")

    def ratio(what: str) -> str:
        return span([r["fits"]["fit, measured mu(I)"][what]["value"] / r["measured"][what]
                     for r in rows], ".2g")

    seg = "segregation_time_dem_over_model"
    lines += ["", "## What it shows", "",
              f"- RMS of phi_s(z, t) over the fitted nodes: paper's closures "
              f"{rng('paper', 'rms')}, measured {rng('measured', 'rms')}, fitted "
              f"{rng('fit, paper mu(I)', 'rms')} (paper mu(I)) and "
              f"{rng('fit, measured mu(I)', 'rms')} (measured mu(I)).",
              f"- The fitted constants against the measured ones (measured mu(I)): cA "
              f"{ratio('cA')} times, cB {ratio('cB')} times.",
              f"- Segregation time DEM / model: paper's {rng('paper', seg)}, measured "
              f"{rng('measured', seg)}, fitted {rng('fit, measured mu(I)', seg)} "
              "(measured mu(I)).",
              f"- In the bottom d_l (not fitted): RMS {rng('fit, measured mu(I)', 'rms_wall')}"
              " with the fit: the layer of small grains against the wall is not in the "
              "model."]
    if levels:
        lines += ["", "## One set of constants for every size ratio of a shear level", "",
                  "`fit_joint` of `segen calibrate` over all the runs of a plate inertial "
                  "number at once (the measured mu(I) of each run), and each run scored "
                  "with the joint constants: RMS of phi_s(z, t) over its fitted nodes; "
                  "segregation time DEM / model. Each run weighs by its number of data. "
                  "The search is in the log of the constants, bounded below by 1e-06: "
                  "a constant near 1e-06 is pushed to zero. Beside them: the run's own "
                  "fit (cB, cA).", ""]
        lines += ["| plate I | fitted | constants | run | RMS | segregation time | "
                  "RMS, the run's own fit |", "|---|---|---|---|---|---|---|"]
        own = {r["name"]: r["scores"]["fit, measured mu(I)"]["rms"] for r in rows}
        for lv in levels:
            const = ", ".join(f"{k} = {v:.3g}" for k, v in lv["values"].items())
            for name, sc in lv["runs"].items():
                lines.append(f"| {_g(lv['plate_inertial_number'])} | "
                             f"{', '.join(lv['fitted'])} | {const} | {name} | "
                             f"{_g(sc['rms'])} | "
                             f"{_g(sc['segregation_time_dem_over_model'])} | "
                             f"{_g(own.get(name))} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    """cA and cB (measured, fitted) and the RMS of each set, against R."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 4.2), layout="constrained")
    levels = sorted({r["plate_inertial_number"] for r in rows}, key=str)
    for k, lev in enumerate(levels):
        sel = sorted((r for r in rows if r["plate_inertial_number"] == lev),
                     key=lambda r: r["size_ratio"])
        name = f"plate I {lev:g}" if isinstance(lev, (int, float)) else "plate I ?"
        R = [r["size_ratio"] for r in sel]
        c = f"C{k}"
        for j, const in enumerate(("cA", "cB")):
            f = [r["fits"]["fit, measured mu(I)"][const] for r in sel]
            ax[j].errorbar(R, [x["value"] for x in f],
                           yerr=[[x["value"] - x["low"] for x in f],
                                 [x["high"] - x["value"] for x in f]],
                           fmt="o-", color=c, capsize=3, label=f"{name}: fitted")
            m = [r["measured"][const] for r in sel]
            lo = [r["measured_interval"][const][0] for r in sel]
            hi = [r["measured_interval"][const][1] for r in sel]
            err = [[v - (v if a is None else a) for v, a in zip(m, lo, strict=True)],
                   [(v if b is None else b) - v for v, b in zip(m, hi, strict=True)]]
            ax[j].errorbar([x + 0.01 for x in R], m, yerr=err, fmt="s:", color=c,
                           mfc="none", capsize=3, label=f"{name}: measured from the grains")
        for key, mk, ls in (("paper", "^", ":"), ("measured", "s", "--"),
                            ("fit, measured mu(I)", "o", "-")):
            ax[2].plot(R, [r["scores"][key]["rms"] for r in sel], marker=mk, ls=ls,
                       color=c, mfc="none" if key != "fit, measured mu(I)" else c,
                       label=f"{name}: {key}")
    from segen.laws.parameters import Closures

    for j, const in enumerate(("cA", "cB")):
        ax[j].axhline(getattr(Closures(), const), color="0.5", lw=0.8, label="the paper's")
        ax[j].set(xlabel="size ratio R", ylabel=const, ylim=(0, None))
    ax[0].set_title("(a) diffusivity: D = cA |gammadot| dbar^2")
    ax[1].set_title("(b) segregation: cB (cE the paper's)")
    ax[2].set(xlabel="size ratio R", ylabel="RMS of phi_s(z, t)", ylim=(0, None),
              title="(c) misfit of each set of constants")
    for a in ax:
        a.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from segen.core.errors import InputError
    from segen.dem.atlas import in_report_order

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="folder of DEM run folders (validation/dem)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--cells", type=int, default=40, help="cells of the solves (40)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args(argv)
    try:
        if args.cells < 4:
            raise InputError(f"--cells {args.cells}: at least 4")
        folder = Path(args.folder)
        if not folder.is_dir():
            raise InputError(f"{folder}: no such folder")
        runs = sorted(d for d in folder.glob("atlas_*") if d.is_dir()
                      and all((d / f).exists() for f in
                              ("fields.nc", "run.json", "compare.json")))
        if not runs:
            raise InputError(f"{folder}: no atlas_* folder with fields.nc, run.json and "
                             "compare.json")
        for d in runs:  # every run's closures checked before the first fit
            _measured(d)
        rows = []
        for d in runs:
            if not args.quiet:
                print(f"atlas_closures: {d.name}", file=sys.stderr, flush=True)
            rows.append(analyse(d, args.cells))
        # The tables by size ratio, then shear (the folder names sort 2.5 before 2).
        rows = [dict(r) for r in in_report_order(rows)]
        runs = [folder / r["name"] for r in rows]
        if not args.quiet:
            print("atlas_closures: joint fits by shear level", file=sys.stderr, flush=True)
        levels = joint_by_level(runs, rows, args.cells)
    except InputError as e:
        print(f"atlas_closures: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(json.dumps({"runs": rows, "levels": levels},
                                               indent=1))
    (out / "table.md").write_text(markdown(rows, args.cells, levels))
    figure(rows, out / "closures.png")
    if not args.quiet:
        print(f"atlas_closures: {out / 'table.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
