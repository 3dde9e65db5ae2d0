"""The DEM comparison: its measures on exact profiles, the budget test, the CLI end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dem_synthetic import make_run
from segen.cli.main import main
from segen.core.io import load
from segen.dem.coarse import coarse_grain, read_run_info
from segen.dem.compare import (
    budget_closure,
    degree_of_mixing,
    gp_terms,
    segregation_time,
    separation,
)
from segen.dem.dump import read_dump

# --- measures on exact profiles ------------------------------------------------------
Z = np.linspace(0.0, 1.0, 20001)


def test_separation_and_mixing_of_a_step_and_a_uniform_profile():
    step = (Z > 0.5).astype(float)  # small grains on top
    assert separation(Z, step) == pytest.approx(-0.5, abs=1e-3)
    assert degree_of_mixing(Z, step) == pytest.approx(0.0, abs=1e-3)
    assert degree_of_mixing(Z, np.full_like(Z, 0.3)) == pytest.approx(1.0, abs=1e-12)
    # a linear profile phi = z: var = 1/12, phibar = 1/2 -> M = 1 - (1/12)/(1/4) = 2/3
    assert degree_of_mixing(Z, Z) == pytest.approx(2.0 / 3.0, rel=1e-6)


def test_segregation_time_of_an_exponential_approach():
    t = np.linspace(0, 50, 5001)
    s = 0.3 - 0.8 * np.exp(-t / 7.0)
    assert segregation_time(t, s, final=0.3) == pytest.approx(7.0, rel=1e-4)
    assert math.isnan(segregation_time(t, np.zeros_like(t) - 0.5, final=0.3))


# --- the budget test -----------------------------------------------------------------
def _ou_records(n_rep, rng, n_int=30, n_sub=40, dt=0.1, tau=0.5, mean=0.3):
    """E = int R dt on a fine step, R an Ornstein-Uhlenbeck rate sampled every n_sub."""
    a = math.exp(-dt / tau)
    x = rng.normal(size=n_rep)
    E = np.zeros(n_rep)
    Es, Rs = [], []
    for _ in range(n_int + 1):
        Es.append(E.copy())
        Rs.append(x + mean)
        for _ in range(n_sub):
            E += (x + mean) * dt
            x = a * x + math.sqrt(1 - a * a) * rng.normal(size=n_rep)
    t = np.arange(n_int + 1) * n_sub * dt
    return t, np.array(Es).T, np.array(Rs).T


def test_budget_closure_standard_error_is_calibrated():
    """A closing budget is within 2 standard errors about 95 % of the time."""
    t, E, R = _ou_records(400, np.random.default_rng(0), mean=1.5)
    tv = np.array([budget_closure(t, e, r)["t_value"] for e, r in zip(E, R, strict=True)])
    frac = float(np.mean(np.abs(tv) > 2))
    assert 0.01 < frac < 0.12, frac
    # a missing term (the mean part of the rate, about 6 standard errors over the record)
    miss = np.array([budget_closure(t, e, r - 1.5)["t_value"] for e, r in zip(E, R, strict=True)])
    assert np.mean(np.abs(miss) > 2) > 0.9


def test_gpe_budget_of_synthetic_dem_fields_closes_and_needs_every_term(tmp_path):
    # the stress columns only add p (which segen.budget needs): the grains are the same
    d = make_run(tmp_path / "run", n_snap=30, gap=5.0, lx=4.0, ly=4.0, seed=3, stress=True,
                 drift=0.02)
    ds = coarse_grain(read_dump(d / "dumps" / "particles.dump"), run=read_run_info(
        d / "run.json"), msd_from=None)
    # the synthetic grains overlap (Phi up to 1.06, outside the schema of segen.budget);
    # every GPE term is linear in Phi, so halving it leaves each t-value as it is
    ds["solids_fraction"] = ds.solids_fraction / 2
    b = gp_terms(ds)
    ok = budget_closure(ds.time.values, b["E_gp"], b["Psi_c"] + b["Psi_gp_measured"])
    assert abs(ok["t_value"]) < 3
    assert ok["change"] < 0  # small grains sink: their GPE falls
    bad = budget_closure(ds.time.values, b["E_gp"], b["Psi_c"])
    assert abs(bad["t_value"]) > 3 * max(abs(ok["t_value"]), 1.0)


# --- the commands end to end ---------------------------------------------------------
@pytest.fixture(scope="module")
def synthetic_run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("dem") / "cell", n_snap=30, gap=5.0, lx=4.0,
                    ly=4.0, seed=5)


def test_coarse_grain_and_dem_compare_commands(synthetic_run, tmp_path, capsys,
                                               monkeypatch):
    d = synthetic_run
    fields = tmp_path / "fields.nc"
    assert main(["coarse-grain", str(d / "dumps" / "particles.dump"), "-o", str(fields)]) == 0
    ds = load(fields)
    for v in ("phi_s", "u", "v", "w", "p", "T_xx", "T_xz", "T_zz", "T_yy", "T_xy", "T_yz",
              "q_s_x", "q_s_y", "q_s_z", "solids_fraction"):
        assert v in ds and ds[v].attrs["units"]
    assert ds.z.attrs["units"] == "m" and ds.time.attrs["units"] == "s"
    assert ds.attrs["periodic"] == "x y" and ds.attrs["grain_density"] == 2500.0
    assert ds.attrs["stress_includes_kinetic"] == 1  # no record in run.json: LAMMPS default
    # the fields are in the schema of segen budget, which runs on them
    capsys.readouterr()
    assert main(["budget", str(fields), "--json"]) == 0
    terms = json.loads(capsys.readouterr().out)
    assert terms
    out = tmp_path / "cmp"
    # the run folder given as '.': the report names it by its real name
    monkeypatch.chdir(d)
    assert main(["dem-compare", ".", "--fields", str(fields), "-o", str(out),
                 "--cells", "30", "-q"]) == 0
    assert json.loads((out / "compare.json").read_text())["run"] == d.name
    assert (out / "report.md").read_text().startswith(f"# DEM against continuum: {d.name}")
    text = (out / "report.md").read_text()
    assert "Closures measured from the particles" in text and "RMS difference" in text
    assert "standard errors" in text
    assert (out / "report.html").read_text().startswith("<!doctype html>")
    for f in ("steady_profiles", "phi_space_time", "separation", "energetics", "rheology"):
        assert (out / "figures" / f"{f}.png").stat().st_size > 1000
    result = json.loads((out / "compare.json").read_text())
    assert result["cell"]["P0_over_W"] == pytest.approx(4.5, rel=0.2)
    assert "paper closures" in result["continuum"]


@pytest.mark.parametrize("argv, message", [
    (["coarse-grain", "missing.dump", "-o", "f.nc", "--grain-density", "1", "--gravity", "1"],
     "not found"),
    (["coarse-grain", "x.dump", "-o", "f.nc", "--window", "0"], "at least 1"),
    (["coarse-grain", "x.dump", "-o", "f.nc"], "run.json"),
    (["dem-compare", "nowhere"], "not found"),
])
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.dump").write_text("")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_dem_compare_checks_its_input_before_making_a_folder(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")  # no fields.nc, no dumps
    for target in (tmp_path / "cmp", run / "compare"):
        argv = ["dem-compare", str(run), "-q"] + (["-o", str(target)]
                                                   if target.parent == tmp_path else [])
        assert main(argv) == 2
        assert "neither fields.nc nor dumps" in capsys.readouterr().err
        assert not target.exists()
    assert main(["dem-compare", str(tmp_path / "missing"), "-o", str(tmp_path / "c2")]) == 2
    assert not (tmp_path / "c2").exists()


def test_gpe_terms_agree_with_the_trapezoidal_rule_on_the_fields(tmp_path):
    """gp_terms (segen.budget) against E_gp, Psi_c and the measured conversion written
    out here from the fields (trapezoidal rule), and the closures' Psi_gps, Psi_gpd
    against the published laws written out here at the fields' local state."""
    from scipy.integrate import trapezoid

    from segen.dem.closures import PAPER_CLOSURES

    d = make_run(tmp_path / "run", n_snap=6, gap=5.0, lx=4.0, ly=4.0, seed=8)
    ds = coarse_grain(read_dump(d / "dumps" / "particles.dump"),
                      run=read_run_info(d / "run.json"), msd_from=None)
    rho, g = float(ds.attrs["grain_density"]), float(ds.attrs["gravity"])
    z = ds.z.values
    Phi, phi = ds.solids_fraction.values, ds.phi_s.values
    mine = {"E_gp": rho * g * trapezoid(Phi * phi * z, z, axis=-1),
            "Psi_c": rho * g * trapezoid(Phi * phi * ds.w.values, z, axis=-1),
            "Psi_q": rho * g * trapezoid(Phi * ds.q_s_z.values, z, axis=-1)}
    theirs = gp_terms(ds)
    np.testing.assert_allclose(mine["E_gp"], theirs["E_gp"], rtol=1e-10)
    scale = np.abs(theirs["Psi_c"]).max()
    np.testing.assert_allclose(mine["Psi_c"], theirs["Psi_c"], rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(mine["Psi_q"], theirs["Psi_gp_measured"], rtol=1e-9,
                               atol=1e-12 * scale)
    # the closures at gammadot = du/dz, dbar = phi d_s + (1 - phi) d_l (Trewhela et al.
    # 2021, Utter & Behringer 2004), written out
    c = PAPER_CLOSURES
    R, d_s, d_l = (float(ds.attrs[k]) for k in ("size_ratio", "d_s", "d_l"))
    gd = np.abs(np.gradient(ds.u.values, z, axis=-1))
    dbar = phi * d_s + (1 - phi) * d_l
    S = (R - 1) + c["cE"] * (1 - phi) * (R - 1) ** 2
    f = c["cB"] * rho * g * gd * dbar**2 * S / ds.p.values
    D = c["cA"] * gd * dbar**2
    dphi = np.gradient(phi, z, axis=-1, edge_order=2)  # segen.budget's derivative
    paper = gp_terms(ds, c)
    gps = -rho * g * trapezoid(Phi * f * phi * (1 - phi), z, axis=-1)
    gpd = rho * g * trapezoid(Phi * D * dphi, z, axis=-1)
    np.testing.assert_allclose(paper["Psi_gps"], gps, rtol=1e-12,
                               atol=1e-12 * np.abs(gps).max())
    np.testing.assert_allclose(paper["Psi_gpd"], gpd, rtol=1e-12,
                               atol=1e-12 * np.abs(gpd).max())


def test_weighted_rms_weights_heights_and_leaves_out_the_missing():
    """By hand: (1*1 + 1*4 + 3*9) / (1 + 1 + 3) = 6.4; the NaN entry (weight 3) is out."""
    from segen.dem.compare import weighted_rms

    err = np.array([[1.0, np.nan], [2.0, 3.0]])
    assert weighted_rms(err, np.array([1.0, 3.0])) == pytest.approx(math.sqrt(6.4), rel=1e-15)
    # equal weights: the plain RMS of the finite entries
    assert weighted_rms(err, np.ones(2)) == pytest.approx(math.sqrt(14 / 3), rel=1e-15)
    assert math.isnan(weighted_rms(np.full((2, 2), np.nan), np.ones(2)))
