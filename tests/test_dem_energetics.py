"""The atlas energetics (segen.dem.energetics, segen dem-atlas) against exact answers.

The Figure-3 fit recovers a known exponent from synthetic points (exactly without
noise, inside its 95 % interval with noise, and no fit below 3 points); the budget test
closes on a table built to close and fails on one with a missing term; the settling and
phase times are those of closed-form series; the verdicts follow the numbers. The
pipeline on a real LAMMPS run is in tests/test_dem_energy.py.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from segen.dem.energetics import (
    balance_time,
    fit_power_law,
    grain_budgets,
    phase_time,
    running_mean,
    settling_time,
    verdicts,
)


def test_fit_recovers_an_exact_power_law():
    x = np.geomspace(1e-3, 10, 6)
    f = fit_power_law(x, 0.7 * x**-0.5)
    assert f is not None
    assert f.exponent == pytest.approx(-0.5, abs=1e-12)
    assert f.prefactor == pytest.approx(0.7, rel=1e-12)
    assert f.exponent_ci[1] - f.exponent_ci[0] < 1e-10
    assert f.r_squared == pytest.approx(1.0)


def test_fit_interval_covers_the_known_exponent_at_the_stated_rate():
    """Log-normal scatter: the 95 % interval holds the true -0.5 in about 95 % of draws."""
    rng = np.random.default_rng(1)
    x = np.geomspace(0.01, 100, 8)
    hits = 0
    trials = 400
    for _ in range(trials):
        y = 2.0 * x**-0.5 * np.exp(rng.normal(0, 0.2, x.size))
        f = fit_power_law(x, y)
        assert f is not None and f.n == 8
        hits += f.exponent_ci[0] <= -0.5 <= f.exponent_ci[1]
    # binomial(400, 0.95): mean 380, sd 4.4
    assert 365 <= hits <= 395


def test_fit_needs_three_points():
    assert fit_power_law([1.0, 2.0], [1.0, 0.7]) is None
    assert fit_power_law([1.0, 2.0, -3.0], [1.0, 0.7, 0.5]) is None  # a log is not finite
    assert fit_power_law([1.0, 2.0, 4.0], [1.0, 0.7, 0.5]) is not None


def test_fits_by_level_fit_each_shear_level_alone():
    """Two levels on exact power laws of different exponents, given in descending order:
    each recovered alone, ascending. Left out: a level with two usable runs (its third
    has no Pe_sr), a level whose runs differ in P0/W, and a run without a level."""
    from segen.dem.atlas import fits_by_level

    same = {"pressure_over_weight": 20.0, "polydispersity": 0.1, "restitution": 0.5}
    rows = [{**same, "plate_inertial_number": 0.3, "Pe_sr": x, "Ri": 0.05 * x**-0.25}
            for x in (3e-3, 5e-3, 8e-3, 1e-2)]
    rows += [{**same, "plate_inertial_number": 0.1, "Pe_sr": x, "Ri": 0.03 * x**-0.3,
              "pressure_over_weight": w}  # P0/W as a run computes it: equal to 9 digits
             for x, w in ((6e-4, 20.0), (2e-4, 19.999999999999996), (4e-4, 20.0))]
    rows += [{**same, "plate_inertial_number": 0.2, "Pe_sr": x, "Ri": 1.0}
             for x in (1e-3, 2e-3, math.nan)]
    rows += [{**same, "plate_inertial_number": 0.5, "Pe_sr": x, "Ri": x,
              "pressure_over_weight": w} for x, w in ((1e-3, 4.5), (2e-3, 4.5), (3e-3, 20.0))]
    rows += [{**same, "plate_inertial_number": None, "Pe_sr": 1e-3, "Ri": 5.0}]
    fits = fits_by_level(rows)
    assert list(fits) == [0.1, 0.3]
    assert fits[0.1].exponent == pytest.approx(-0.3, abs=1e-12)
    assert fits[0.1].prefactor == pytest.approx(0.03, rel=1e-10) and fits[0.1].n == 3
    assert fits[0.3].exponent == pytest.approx(-0.25, abs=1e-12)
    assert fits[0.3].prefactor == pytest.approx(0.05, rel=1e-10) and fits[0.3].n == 4
    # the same level with one run's settings made equal is fitted
    for r in rows:
        r["pressure_over_weight"] = 20.0
    assert fits_by_level(rows)[0.5].exponent == pytest.approx(1.0, abs=1e-12)


def test_the_atlas_profile_is_strict_json():
    """An empty interior's NaN statistics and the profile's NaN nodes become null."""
    import json

    from segen.dem.atlas import _strict

    prof = {"I": np.array([np.nan, 0.05, np.inf]), "interior": np.array([False, True, False]),
            "min": math.nan, "median": 0.05, "share_in_law_range": math.nan}
    out = json.loads(json.dumps(_strict(prof), allow_nan=False))
    assert out == {"I": [None, 0.05, None], "interior": [False, True, False], "min": None,
                   "median": 0.05, "share_in_law_range": None}


def _distance(folder, paper, measured):
    """A compare.json holding only the continuum block, as segen dem-compare writes it."""
    from segen.dem.atlas import DISTANCES

    folder.mkdir()
    block = {name: dict(zip(DISTANCES, values, strict=True)) for name, values in
             (("paper closures", paper), ("calibrated closures", measured))}
    (folder / "compare.json").write_text(json.dumps({"continuum": block}))
    return folder


def test_continuum_distance_is_read_from_compare_json(tmp_path):
    """Each number of dem-compare's continuum block, None for NaN, None without the file."""
    from segen.dem.atlas import DISTANCES, continuum_distance

    paper = [0.1, 0.12, 0.13, 0.09, 0.02, 0.75]
    # json writes a Python NaN as NaN, which json reads back as a float NaN
    measured = [0.04, 0.09, 0.14, 0.12, 0.03, math.nan]
    d = continuum_distance(_distance(tmp_path / "run", paper, measured))
    assert d == {"paper": dict(zip(DISTANCES, paper, strict=True)),
                 "measured": {**dict(zip(DISTANCES, measured, strict=True)),
                              "segregation_time_ratio_dem_over_continuum": None}}
    assert continuum_distance(tmp_path) is None


def test_the_distance_section_counts_the_runs_the_measured_closures_bring_closer(tmp_path):
    """Two runs: the measured closures bring phi_s(z, t) closer in one of them."""
    from segen.dem.atlas import _distance_section, continuum_distance

    rows = []
    for name, st_paper, st_measured in (("a", 0.13, 0.10), ("b", 0.11, 0.15)):
        folder = _distance(tmp_path / name, [0.1, 0.1, st_paper, 0.1, 0.01, 0.8],
                           [0.05, 0.1, st_measured, 0.1, 0.01, 0.4])
        rows.append({"name": name, "continuum_distance": continuum_distance(folder)})
    text = "\n".join(_distance_section(rows))
    assert "| a | 0.1; 0.05 | 0.1; 0.1 | 0.13; 0.1 | 0.1; 0.1 | 0.01; 0.01 | 0.8; 0.4 |" in text
    assert ("RMS 0.11-0.13 with the paper's closures, 0.1-0.15 with the measured ones, "
            "which bring it closer in 1 of 2 run(s) with both") in text
    assert "0.8 with the paper's closures, 0.4 with the measured ones" in text
    assert "No run has" in "\n".join(_distance_section([{"name": "c",
                                                           "continuum_distance": None}]))
    # a run without the measured closures' value is not counted among the comparable
    third = _distance(tmp_path / "c", [0.1] * 6, [0.1, 0.1, None, 0.1, 0.1, 0.1])
    rows.append({"name": "c", "continuum_distance": continuum_distance(third)})
    assert "closer in 1 of 2 run(s) with both" in "\n".join(_distance_section(rows))


def _table(n=400, bias=0.0, seed=0):
    """An energy.txt whose KE and GPE budgets close up to sampling noise (+ ``bias``)."""
    rng = np.random.default_rng(seed)
    dt = 0.5
    t = np.arange(n + 1) * dt
    P_plate = 100 + rng.normal(0, 5, n + 1)
    P_grav = rng.normal(0, 3, n + 1)
    D = 100 + rng.normal(0, 5, n + 1)
    U = 50 + rng.normal(0, 1, n + 1)
    E_k = np.zeros(n + 1)
    E_gp = np.zeros(n + 1)
    for k in range(1, n + 1):
        E_k[k] = (E_k[k - 1] + dt * (P_plate[k] + P_grav[k] - D[k] + bias)
                  - (U[k] - U[k - 1]) + rng.normal(0, 0.5))
        E_gp[k] = E_gp[k - 1] - dt * P_grav[k] + rng.normal(0, 0.5)
    nan = np.nan
    for a in (P_plate, P_grav, D):
        a[0] = nan
    return {"step": np.arange(n + 1) * 100.0, "time": t, "E_k": E_k, "E_gp": E_gp,
            "U_el": U, "P_plate": P_plate, "P_wall": np.zeros(n + 1), "P_gravity": P_grav,
            "P_contact": P_plate - D, "D_contacts": D, "P_now": np.zeros(n + 1)}


def test_grain_budgets_close_and_a_missing_term_is_found():
    b = grain_budgets(_table())
    assert b["ke"]["closes"] and b["gpe"]["closes"]
    assert abs(b["ke"]["t_value"]) <= 3 and b["ke"]["n"] == 400
    # a power of 1 % of the plate's missing from the budget: 200 units over the record,
    # against a standard error of about sqrt(400) 0.5 = 10
    bad = grain_budgets(_table(bias=1.0))
    assert not bad["ke"]["closes"] and bad["ke"]["residual"] == pytest.approx(200, rel=0.15)
    assert bad["gpe"]["closes"]
    half = grain_budgets(_table(), start=0.5)
    assert half["ke"]["n"] == 201  # the intervals ending at rows 200 .. 400


def test_running_mean_of_a_line_is_the_line_inside():
    a = np.arange(20.0)
    m = running_mean(a, 5)
    assert np.allclose(m[2:-2], a[2:-2])
    assert m[0] == pytest.approx(1.0)  # [0, 1, 2]


def test_settling_time_of_an_exponential_approach():
    """E = 1 - exp(-t/tau) is within 5 % of its change from t = tau ln 20 on."""
    tau = 2.0
    t = np.linspace(0, 40 * tau, 40001)
    E = 1 - np.exp(-t / tau)
    ts = settling_time(t, E, band=0.05, window=1)
    assert ts == pytest.approx(tau * math.log(20), rel=1e-3)
    # still rising linearly at the end: not settled
    assert settling_time(t, t, window=1) is None
    assert settling_time(t[:3], E[:3]) is None


def test_balance_time_of_an_exponential_approach():
    """E = A (1 - exp(-t/tau)) against a constant scale S: |dE/dt| = (A/tau) exp(-t/tau)
    falls to 0.01 S at t = tau ln(100 A / (tau S)); the windowed rate (w rows each side)
    is the exact rate at the centre to second order in the window."""
    tau, A, S = 3.0, 50.0, 100.0
    t = np.linspace(0, 30 * tau, 30001)
    E = A * (1 - np.exp(-t / tau))
    tb = balance_time(t, E, np.full(t.size, S), half_window=2)
    assert tb == pytest.approx(tau * math.log(100 * A / (tau * S)), rel=1e-4)
    # still changing at 2 % of the scale at the end: not balanced
    assert balance_time(t, 0.02 * S * t, np.full(t.size, S), half_window=2) is None


def test_phase_time_of_a_cosine():
    t = np.linspace(0, 3.0, 3001)
    p = phase_time(t, np.cos(t), window=1)
    assert p["time"] == pytest.approx(math.pi / 2, abs=1e-6)
    assert p["positive_then_negative"] and p["crossings"] == 1
    # noise near the balance: crossings at pi/2 (first) and 3 pi/2 + 2 pi (last) of a
    # cosine that ends negative
    t2 = np.linspace(0, 2 * math.pi + 3.0, 20001)
    q = phase_time(t2, np.cos(t2) - 0.2, window=1)
    assert q["time"] == pytest.approx(math.acos(0.2), abs=1e-6)
    assert q["last_time"] == pytest.approx(2 * math.pi + math.acos(0.2), abs=1e-6)
    assert q["crossings"] == 3 and q["positive_then_negative"]
    never = phase_time(t, 1 + 0 * t, window=1)
    assert never["time"] is None and not never["positive_then_negative"]


def test_phase_tail_is_the_last_fifth_with_its_batch_means_error():
    # 100 samples: the last fifth is 5 blocks of 4 with means 1..5 (by hand: mean 3,
    # standard error sqrt(2.5 / 5))
    p = np.concatenate([np.linspace(1.0, -1.0, 80), np.repeat([1.0, 2, 3, 4, 5], 4)])
    q = phase_time(np.arange(100.0), p, window=1)
    assert q["tail"] == pytest.approx(3.0, abs=1e-12)
    assert q["tail_standard_error"] == pytest.approx(math.sqrt(0.5), abs=1e-12)
    assert not q["positive_then_negative"]  # it ends positive
    assert phase_time(np.arange(6.0), np.ones(6))["tail_standard_error"] is None


def _row(pe_sr, ri, pe, M, phase=True, t_ke=1.0, t_gp=50.0):
    return {"Pe_sr": pe_sr, "Ri": ri, "Pe": pe, "M": M, "Psi_gps_negative": 1.0,
            "phase": {"time": 10.0 if phase else None, "positive_then_negative": phase,
                      "crossings": 1 if phase else 0},
            "ke_equilibrium_strain": t_ke, "gpe_equilibrium_strain": t_gp,
            "budgets": {"ke": {"t_value": 0.5, "relative": 1e-6, "closes": True},
                        "gpe": {"t_value": -0.2, "relative": 1e-7, "closes": True}}}


def test_verdicts_follow_the_numbers():
    x = np.geomspace(0.01, 1, 4)
    rows = [_row(p, 3 * p**-0.5, pe, 4 / pe * math.tanh(pe / 4))
            for p, pe in zip(x, (2.0, 5.0, 20.0, 80.0), strict=True)]
    v = {r["claim"]: r["verdict"] for r in verdicts(rows)}
    assert v["Ri ~ Pe_sr^(-1/2)"].startswith("consistent")
    assert v["the KE reaches its equilibrium much faster than the GPE"] == "matches"
    assert next(val for k, val in v.items() if k.startswith("two energetic")) == "matches"
    assert next(val for k, val in v.items() if k.startswith("M is set")).startswith("matches")
    assert next(val for k, val in v.items() if k.startswith("(segen's check)")) == "holds"
    # an exponent of -1 is not -1/2 (exact points: a zero-width interval)
    steep = [_row(p, 3 * p**-1.0, 5.0, 0.5) for p in x]
    assert verdicts(steep)[3]["verdict"].startswith("does not match")
    # two runs: no fit, no trend
    two = {r["claim"]: r for r in verdicts(rows[:2])}
    assert two["Ri ~ Pe_sr^(-1/2)"]["verdict"] == "not testable"
    assert "at least 3" in two["Ri ~ Pe_sr^(-1/2)"]["evidence"]
    # no sign change in a run whose GPE has not settled: not counted against the claim
    short = [_row(0.1, 1.0, 5.0, 0.5), _row(0.2, 0.8, 6.0, 0.4, phase=False, t_gp=None)]
    assert verdicts(short)[1]["verdict"].startswith("matches in 1 of 1")
    # a GPE not settled within its record counts as later than the record's end
    late = [_row(0.1, 1.0, 5.0, 0.5, t_ke=2.0, t_gp=None) | {"strain_of_record": 100.0}]
    assert verdicts(late)[2]["verdict"] == "matches"
    json.dumps(verdicts(rows))  # plain strings
    # a steady Psi_gpd within 2 standard errors of zero is named in the evidence
    flat = [_row(0.1, 1.0, 5.0, 0.5) | {"name": "a"}, _row(0.2, 0.8, 6.0, 0.4) | {"name": "b"}]
    flat[0]["phase"] |= {"tail": -1e-5, "tail_standard_error": 1e-5}
    flat[1]["phase"] |= {"tail": -1e-4, "tail_standard_error": 1e-5}
    evidence = verdicts(flat)[1]["evidence"]
    assert "within 2 standard errors of zero in 1 run(s) (a)" in evidence
    assert "zero in" not in verdicts(flat[1:])[1]["evidence"]


def test_the_report_orders_runs_by_size_ratio_then_shear_not_by_name():
    from segen.dem.atlas import in_report_order

    rows = [{"name": n, "size_ratio": r, "plate_inertial_number": i}
            for n, r, i in [("atlas_r2_i0.3", 2.0, 0.3), ("atlas_r2.5_i0.1", 2.5, 0.1),
                            ("atlas_r2_i0.1", 2.0, 0.1), ("other_r2", 2.0, None),
                            ("atlas_r1.25_i0.3", 1.25, 0.3)]]
    assert sorted(r["name"] for r in rows)[1] == "atlas_r2.5_i0.1"  # names mislead
    assert [r["name"] for r in in_report_order(rows)] == [
        "atlas_r1.25_i0.3", "atlas_r2_i0.1", "atlas_r2_i0.3", "other_r2", "atlas_r2.5_i0.1"]
