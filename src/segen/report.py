"""The study report: tables, fits, figures and the comparison with the paper.

:func:`write_report` turns the run summaries of a study into ``report.md``, an HTML
rendering with the figures inline, ``fits.json`` and the figures (PNG and PDF). For
the paper's study (``kind = "paper"``) it adds the paper's figures 1-3 and a
point-by-point comparison with the paper's claims, each verdict computed from the
runs.
"""

from __future__ import annotations

import html
import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .io import atomic_write_text, load
from .parameters import Parameters
from .rheology import regularisation_constants
from .steady import steady_state
from .study import PowerLawFit, Study, fit_power_law

__all__ = ["write_report", "resolution_check", "exact_check", "fits_of"]

#: Resolution criterion of the study (issue: Ri and M change by < 2e-4 on doubling).
RESOLUTION_TOL = 2e-4


def _key(r: dict[str, Any]) -> tuple[float, float]:
    return (float(r["mu0"]), float(r["size_ratio"]))


def _run_of(slug: str) -> str:
    """The run a slug names, without its resolution (pairs a run with its check)."""
    return slug.rsplit("_N=", 1)[0]


def resolution_check(
    rows: list[dict[str, Any]], check_rows: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """Per run: relative change of Ri and absolute change of M at the doubled resolution."""
    by = {_run_of(r["slug"]): r for r in check_rows}
    out = []
    for r in rows:
        c = by.get(_run_of(r["slug"]))
        if c is None:
            continue
        out.append({
            "mu0": r["mu0"], "size_ratio": r["size_ratio"], "n_cells": r["n_cells"],
            "n_check": c["n_cells"], "dRi_rel": abs(c["Ri"] / r["Ri"] - 1.0),
            "dM": abs(c["M"] - r["M"]), "dE_gp": abs(c["E_gp"] - r["E_gp"]),
        })
    return out


def exact_check(specs: list[Parameters], rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per run: integrated steady values against the semi-analytic steady state."""
    out = []
    for prm, r in zip(specs, rows, strict=True):
        try:
            ss = steady_state(prm)
        except NotImplementedError:  # mixed constant/shear closures: no closed form
            continue
        out.append({
            "mu0": r["mu0"], "size_ratio": r["size_ratio"],
            "dE_gp": r["E_gp"] - ss.E_gp, "dM": r["M"] - ss.M, "dRi_rel": r["Ri"] / ss.Ri - 1.0,
            "E_gp_exact": ss.E_gp, "M_exact": ss.M, "Ri_exact": ss.Ri,
        })
    return out


def fits_of(rows: list[dict[str, Any]]) -> dict[str, PowerLawFit]:
    """The study's power laws: Ri vs Pe_sr (secant and tangent Sc) and M vs Pe."""
    Ri = [r["Ri"] for r in rows]
    return {
        "Ri_vs_Pe_sr": fit_power_law([r["Pe_sr"] for r in rows], Ri, "Pe_sr", "Ri"),
        "Ri_vs_Pe_sr_tangent": fit_power_law([r["Pe_sr_tangent"] for r in rows], Ri,
                                             "Pe_sr_tangent", "Ri"),
        "M_vs_Pe": fit_power_law([r["Pe"] for r in rows], [r["M"] for r in rows], "Pe", "M"),
    }


def _fmt(v: Any, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    return format(float(v), spec)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _fit_text(f: PowerLawFit) -> str:
    return (f"`{f.y_name} = {f.prefactor:.3g} {f.x_name}^({f.exponent:.3f})`, exponent 95 % CI "
            f"[{f.exponent_ci[0]:.3f}, {f.exponent_ci[1]:.3f}], R² = {f.r_squared:.3f}, n = {f.n}")


def _figures(study: Study, rows: list[dict[str, Any]], check_rows: list[dict[str, Any]],
             out: Path, fits: dict[str, PowerLawFit]) -> list[tuple[str, str]]:
    """Make the figures; returns (stem relative to out, caption) pairs."""
    from .plotting import (
        energetics_figure,
        resolution_figure,
        save_figure,
        scaling_figure,
        space_time_figure,
    )

    figs: list[tuple[str, str]] = []
    fdir = out / "figures"
    files = {_key(r): out / "runs" / f"{s.slug}.nc" for r, s in zip(rows, study.runs, strict=True)}
    if study.kind == "paper":
        k1 = (0.5, 2.5)
        if k1 in files:
            save_figure(space_time_figure(load(files[k1])), fdir / "fig1_space_time")
            figs.append(("figures/fig1_space_time", "fig1"))
        k2 = sorted(k for k in files if k[0] == 0.8)
        if k2:
            save_figure(energetics_figure([load(files[k]) for k in k2]), fdir / "fig2_energetics")
            figs.append(("figures/fig2_energetics", "fig2"))
    save_figure(scaling_figure(rows, ri_fit=fits.get("Ri_vs_Pe_sr")), fdir / "fig3_scaling")
    figs.append(("figures/fig3_scaling", "fig3"))
    save_figure(scaling_figure(rows, ri_fit=fits.get("Ri_vs_Pe_sr_tangent"),
                               pe_sr_key="Pe_sr_tangent"), fdir / "fig3_scaling_tangent")
    figs.append(("figures/fig3_scaling_tangent", "fig3t"))
    if check_rows:
        save_figure(resolution_figure(rows, check_rows), fdir / "resolution")
        figs.append(("figures/resolution", "resolution"))
    return figs


_CAPTIONS = {
    "fig1": (
        "**Figure 1 (b, c)** — mu0 = 0.5, R = 2.5. Left: the small-grain concentration "
        "phi(th, zh). The normally graded start (small grains on top) holds until the shear "
        "has spread through the layer (th ~ 1); small grains then percolate down through the "
        "large ones, the layer overturns and settles, at th ~ 1e4, into a steady inversely "
        "graded state with a diffuse interface kept by shear-induced remixing. Right: velocity "
        "profiles uh(zh): the impulsively started plate shears a thin top layer first; by "
        "th ~ 1 the profile is established; later changes follow the concentration through "
        "dbar in I (the large-grain layer shears less, by the size ratio)."
    ),
    "fig2": (
        "**Figure 2** — mu0 = 0.8, all six R. (a) Psi_gps (solid) is negative throughout: "
        "segregation always consumes the GPE of the small grains; Psi_gpd (dashed) is positive "
        "(diffusion also lowers the GPE) until the phase time, then negative (diffusion raises "
        "it) until the two balance. (b) Sigma_k and Psi_mu: plate work and frictional "
        "dissipation, nearly equal after the momentum transient (th ~ 1). (c) dE_k/dt dies "
        "within th ~ 1-10; dE_gp/dt (x 1e5) only at th ~ 1e4-1e5. Larger R segregates faster "
        "and further."
    ),
    "fig3": (
        "**Figure 3** — all runs. (a) energy partition E_gp/E_me and E_k/E_me vs Pe_sr "
        "(secant Sc); (b) Ri vs Pe_sr with the fitted power law; (c) M vs Pe with the exact "
        "cE = 0 curve (4/Pe) tanh(Pe/4) for reference."
    ),
    "fig3t": "**Figure 3, tangent Sc** — as Figure 3 with the tangent granular viscosity in Sc.",
    "resolution": (
        "**Resolution check** — change of Ri (relative) and M (absolute) when the cells are "
        "doubled, per run, against the 2e-4 criterion."
    ),
}


def _paper_comparison(rows: list[dict[str, Any]], fits: dict[str, PowerLawFit],
                      I1: float) -> str:
    """Point-by-point comparison with the paper's claims, verdicts computed from runs."""
    n = len(rows)
    phased = [r for r in rows if r["phase_time"] is not None]
    psr = np.array([r["Pe_sr"] for r in rows])
    psr_t = np.array([r["Pe_sr_tangent"] for r in rows])
    pe = np.array([r["Pe"] for r in rows])
    M = np.array([r["M"] for r in rows])
    Sc = np.array([r["Sc"] for r in rows])
    ratios = [r["gpe_equilibrium_time"] / r["ke_equilibrium_time"] for r in rows
              if r["gpe_equilibrium_time"] and r["ke_equilibrium_time"]]
    ke_t = [r["ke_equilibrium_time"] for r in rows if r["ke_equilibrium_time"]]
    gpe_t = [r["gpe_equilibrium_time"] for r in rows if r["gpe_equilibrium_time"]]
    ws = np.array([r["wall_stress"] for r in rows])
    deep = [r for r in rows if r["mu0"] >= 0.8]
    i_deep = max((r["inertial_max"] for r in deep), default=float("nan"))
    kpart = np.array([1.0 - r["E_gp_fraction"] for r in rows])
    f_s, f_t = fits["Ri_vs_Pe_sr"], fits["Ri_vs_Pe_sr_tangent"]
    half_in = lambda f: f.exponent_ci[0] <= -0.5 <= f.exponent_ci[1]  # noqa: E731
    i_lo, i_hi = int(np.argmin(pe)), int(np.argmax(pe))
    items = []
    items.append((
        "Two energetic phases (Psi_gpd positive, then negative; Psi_gps always negative)",
        "matches" if len(phased) == n else f"matches in {len(phased)} of {n} runs",
        f"Psi_gpd changes sign in {len(phased)} of {n} runs, at th = "
        f"{min(r['phase_time'] for r in phased):.3g} to {max(r['phase_time'] for r in phased):.3g}"
        if phased else "no run shows a sign change",
    ))
    items.append((
        "KE reaches its equilibrium much faster than the GPE",
        "matches" if ratios and min(ratios) > 100 else "partly",
        f"shear-friction balance (1 %) at th = {min(ke_t):.2g} .. {max(ke_t):.2g}; "
        f"segregation-diffusion balance at th = {min(gpe_t):.3g} .. {max(gpe_t):.3g}; ratio "
        f"{min(ratios):.3g} .. {max(ratios):.3g}" if ratios else "not determined",
    ))
    items.append((
        "Ri ~ Pe_sr^(-1/2)",
        (f"consistent: -1/2 is inside the 95 % CI; best fit {f_s.exponent:.2f}" if half_in(f_s)
         else f"does not match: best fit {f_s.exponent:.2f}, -1/2 outside the 95 % CI"),
        f"secant Sc: {_fit_text(f_s)}; tangent Sc: {_fit_text(f_t)}",
    ))
    items.append((
        "over 0.4 <= Pe_sr <= 300",
        "does not match" if (psr.max() < 0.4 or psr.min() > 300) else
        ("matches" if psr.min() <= 0.4 and psr.max() >= 300 else "partly"),
        f"our Pe_sr spans {psr.min():.2g} .. {psr.max():.2g} (secant) and {psr_t.min():.2g} .. "
        f"{psr_t.max():.2g} (tangent), because Sc = nu_g/D0 = {Sc.min():.2g} .. {Sc.max():.2g}: "
        "in a dense flow the granular viscosity mu p/(rho Phi gammadot) exceeds the diffusivity "
        "cA gammadot dbar^2 by mubar/(Phi cA I^2) ~ 1e4-1e7, so Pe_sr = Pe/Sc sits four to six "
        "decades "
        "below Pe. The paper's range would need Sc < 1, which no definition built from the "
        "paper's own laws gives; we report the comparison rather than tune Sc",
    ))
    order = np.argsort(pe)
    monotone = bool(np.all(np.diff(M[order]) < 0))
    logistic = 4.0 / pe * np.tanh(pe / 4.0)
    m_ok = monotone and M[i_lo] > 0.95 and M[i_hi] < 0.1
    dev_abs = float(np.abs(M - logistic).max())
    dev_rel = float((np.abs(M - logistic) / logistic).max())
    items.append((
        "M from about 0.99 at Pe ~ 1 down to about 0.05 at Pe ~ 1e2",
        "matches" if m_ok else ("matches in trend" if monotone else "does not match"),
        f"M = {M[i_lo]:.3f} at the smallest Pe = {pe[i_lo]:.3g} and M = {M[i_hi]:.3f} at the "
        f"largest Pe = {pe[i_hi]:.3g}; M {'falls monotonically' if monotone else 'is not monotone'}"
        f" with Pe. With Pe built on S(phibar), M stays within {dev_abs:.3f} (at most "
        f"{dev_rel:.0%} relative) of the exact cE = 0 curve (4/Pe) tanh(Pe/4): Pe sets the "
        "mixing state to that accuracy, the size ratio acting beyond Pe through the "
        "asymmetry cE (1 - phi)(R - 1)^2 of S; a power law fits M poorly "
        f"({_fit_text(fits['M_vs_Pe'])})",
    ))
    rho_s = float(stats.spearmanr(psr, kpart)[0])
    k_hi = float(kpart[int(np.argmax(psr))])
    items.append((
        "Energy partition: KE much smaller than GPE at low Pe_sr, comparable or larger at high",
        "matches" if rho_s > 0.5 and k_hi >= 0.5 else ("partly" if rho_s > 0 else "does not match"),
        f"E_k/E_me ranges {kpart.min():.3f} .. {kpart.max():.3f} and grows with Pe_sr (Spearman "
        f"rank correlation {rho_s:.2f}); at the largest Pe_sr it is {k_hi:.3f}. The KE share is "
        "smallest for deep layers (large mu0: Fr^2 = u0^2/(g h) small) with small R (weak "
        "segregation, GPE near its mixed value 1/4)",
    ))
    items.append((
        "What mu0 does",
        "explained",
        f"with the plate velocity imposed the steady wall friction tau/p0 is "
        f"{ws.min():.3f} .. {ws.max():.3f} in all runs, never mu0: mu0 only sets the depth "
        "h = (mu0/mu1 - 1) p0/(rho Phi g). "
        + (f"For mu0 >= 0.8 the whole layer sits below I1 = {I1:.3g} (largest steady I "
           f"{i_deep:.2g}), on the regularised branch of mu(I), so E_k and Ri there depend on "
           "alpha" if deep and i_deep <= I1 else
           f"For mu0 >= 0.8 the largest steady I is {i_deep:.2g}"),
    ))
    table = _table(["paper's claim", "verdict", "what the runs show"],
                   [[a, b, c] for a, b, c in items])
    return table


def write_report(study: Study, rows: list[dict[str, Any]], check_rows: list[dict[str, Any]],
                 out: str | os.PathLike[str],
                 failed: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Write ``report.md``, ``report.html``, ``fits.json`` and the figures into ``out``.

    ``failed`` lists the runs that failed (``slug`` and ``error``); the report names
    them and why, and says that a rerun retries them (docs/faults.md).
    """
    out = Path(out)
    fits = fits_of(rows) if len(rows) >= 3 else {}
    res = resolution_check(rows, check_rows)
    exact = exact_check([s.parameters for s in study.runs], rows)
    figs = _figures(study, rows, check_rows, out, fits) if rows else []
    atomic_write_text(out / "fits.json", json.dumps({k: f.as_dict() for k, f in fits.items()},
                                                     indent=2))
    r0 = rows[0] if rows else {}
    md: list[str] = [f"# segen study: {study.name}", ""]
    if study.description:
        md += [study.description, ""]
    md += [
        "## How the numbers were obtained",
        "",
        f"- {len(rows)} runs, finite volumes with {r0.get('n_cells')} cells (resolution check at "
        f"{check_rows[0]['n_cells'] if check_rows else '—'}), integrator {r0.get('method')} with "
        f"rtol = {r0.get('rtol')}, atol = {r0.get('atol')}, analytic banded Jacobian.",
        f"- Each run starts at rest ({r0.get('initial')} start), plate started impulsively, and "
        f"stops by the steady-state criterion (remaining change of phi and uh below "
        f"{r0.get('steady_tol')}); {sum(bool(r['steady']) for r in rows)} of {len(rows)} runs "
        "ended steady.",
        f"- Machine: {os.cpu_count()} cores, Python {platform.python_version()}; total integration "
        f"time {sum(r['wall_time_s'] for r in rows):.1f} s (+ "
        f"{sum(r['wall_time_s'] for r in check_rows):.1f} s for the check).",
        "- Energies in units of rho Phi g h^2 per unit area, rates in rho Phi g h u0; E_k is the "
        "mixture KE (Fr^2/2) int uh^2; Pe, Sc, Pe_sr from the parameters at the reference state "
        "(secant granular viscosity; tangent as variant).",
        "",
        "## Runs",
        "",
    ]
    head = ["mu0", "R", "h [mm]", "Pe", "Sc", "Pe_sr", "Fr", "Ri", "E_gp/E_me", "M",
            "phase th", "resid GPE", "resid KE", "wall [s]"]
    md.append(_table(head, [[
        _fmt(r["mu0"]), _fmt(r["size_ratio"]), _fmt(1e3 * r["h"], ".3g"), _fmt(r["Pe"]),
        _fmt(r["Sc"], ".3g"), _fmt(r["Pe_sr"], ".3g"), _fmt(r["Fr"], ".3g"), _fmt(r["Ri"], ".5g"),
        _fmt(r["E_gp_fraction"], ".4f"), _fmt(r["M"], ".5f"), _fmt(r["phase_time"], ".4g"),
        _fmt(r["budget_residual_gp"], ".1e"), _fmt(r["budget_residual_k"], ".1e"),
        _fmt(r["wall_time_s"], ".2f")] for r in rows]))
    if failed:
        md += ["", f"## Failed runs ({len(failed)}: not written, not in the tables or fits; "
               "a rerun retries them)", ""]
        md += [f"- {r['slug']}: {r['error']}" for r in failed]
    md += ["", "## Checks", ""]
    if res:
        worst_ri = max(x["dRi_rel"] for x in res)
        worst_m = max(x["dM"] for x in res)
        ok = worst_ri < RESOLUTION_TOL and worst_m < RESOLUTION_TOL
        md += [
            f"**Resolution** ({res[0]['n_cells']} -> {res[0]['n_check']} cells): largest relative "
            f"change of Ri {worst_ri:.2e}, largest change of M {worst_m:.2e} — "
            f"{'below' if ok else 'NOT below'} the {RESOLUTION_TOL:g} criterion.", "",
        ]
    if exact:
        md += [
            "**Exact steady state** (segen.steady, independent of the time integration): largest "
            f"|E_gp - exact| = {max(abs(x['dE_gp']) for x in exact):.2e}, |M - exact| = "
            f"{max(abs(x['dM']) for x in exact):.2e}, |Ri/exact - 1| = "
            f"{max(abs(x['dRi_rel']) for x in exact):.2e} (discretisation error, second order).",
            "",
        ]
    md += [
        f"**Grid**: largest cell Péclet number {max(r['cell_peclet'] for r in rows):.3g} "
        "(the centred flux keeps 0 <= phi <= 1 up to 2); phi stayed within "
        f"[{min(r['phi_min'] for r in rows):.3g}, {max(r['phi_max'] for r in rows):.3g}].", "",
        "**Budgets**: largest |residual| GPE "
        f"{max(abs(r['budget_residual_gp']) for r in rows):.1e}, KE "
        f"{max(abs(r['budget_residual_k']) for r in rows):.1e}; largest relative mass error "
        f"{max(abs(r['mass_error']) for r in rows):.1e}.", "",
    ]
    if fits:
        md += ["## Scaling fits (least squares in log space, 95 % confidence intervals)", ""]
        md += [f"- Ri vs Pe_sr (secant Sc): {_fit_text(fits['Ri_vs_Pe_sr'])}",
               f"- Ri vs Pe_sr (tangent Sc): {_fit_text(fits['Ri_vs_Pe_sr_tangent'])}",
               f"- M vs Pe: {_fit_text(fits['M_vs_Pe'])}", ""]
    if study.kind == "paper" and fits:
        I1 = regularisation_constants(study.runs[0].parameters.rheology).I1
        md += ["## Comparison with the paper", "", _paper_comparison(rows, fits, I1), ""]
    if figs:
        md += ["## Figures", ""]
        for stem, cap in figs:
            md += [f"![{cap}]({stem}.png)", "", _CAPTIONS.get(cap, ""), ""]
    text = "\n".join(md) + "\n"
    atomic_write_text(out / "report.md", text)
    atomic_write_text(out / "report.html", _html(text, study.name))
    return {"rows": rows, "check_rows": check_rows, "fits": fits, "resolution": res,
            "exact": exact, "figures": figs}


def _html(markdown: str, title: str) -> str:
    """A small Markdown-to-HTML rendering (headings, tables, lists, images, paragraphs)."""
    import re

    def inline(s: str) -> str:
        s = html.escape(s)
        s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"`(.+?)`", r"<code>\1</code>", s)
        return s

    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
           "<style>body{font-family:sans-serif;max-width:70em;margin:auto;padding:1em}"
           "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #bbb;"
           "padding:2px 6px}img{max-width:100%}</style></head><body>"]
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                if not set(lines[i]) <= set("|-"):
                    rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            out.append("<table><tr>" + "".join(f"<th>{inline(c)}</th>" for c in rows[0]) + "</tr>")
            for r in rows[1:]:
                out.append("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>")
            out.append("</table>")
            continue
        m = re.match(r"^(#+) (.*)", ln)
        img = re.match(r"^!\[(.*)\]\((.*)\)$", ln)
        if m:
            k = len(m.group(1))
            out.append(f"<h{k}>{inline(m.group(2))}</h{k}>")
        elif img:
            alt, src = html.escape(img.group(1)), html.escape(img.group(2))
            out.append(f"<p><img alt='{alt}' src='{src}'></p>")
        elif ln.startswith("- "):
            out.append("<ul>")
            while i < len(lines) and lines[i].startswith("- "):
                out.append(f"<li>{inline(lines[i][2:])}</li>")
                i += 1
            out.append("</ul>")
            continue
        elif ln.strip():
            out.append(f"<p>{inline(ln)}</p>")
        i += 1
    out.append("</body></html>")
    return "\n".join(out)
