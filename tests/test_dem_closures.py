"""Closures measured from fields built with known constants.

The synthetic fields obey the model's laws with constants unlike the paper's
(mu1 0.30, mu2 0.62, cA 0.05, cB 0.5, cE 1.2), written out here from the equations
(Jop et al. 2006; Trewhela et al. 2021; Utter & Behringer 2004), so a measurement that
returned the paper's values, or mixed up a factor, fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from segen.core.errors import InputError
from segen.dem.closures import (
    SEGREGATION_LAW_RANGE,
    Estimate,
    fit_diffusivity,
    fit_friction,
    fit_segregation,
    inertial_number_profile,
    measure_closures,
    regressor_correlation,
)

RHO, G, PHI_B = 2500.0, 9.81, 0.58
DL, R = 1.0e-3, 2.0
DS = DL / R
H = 7 * DL
TRUE = {"mu1": 0.30, "mu2": 0.62, "I0": 0.069, "cA": 0.05, "cB": 0.5, "cE": 1.2}


def synthetic_fields(noise=0.0, n_t=60, n_z=57, seed=0):
    rng = np.random.default_rng(seed)
    z = np.linspace(0, H, n_z)
    t = np.linspace(0.0, 3.0, n_t)
    # interface moving down and spreading: phi from ~0.1 (bottom) ... a graded start
    zc = H * (0.3 + 0.4 * np.exp(-t))
    wid = DL * (0.8 + 0.6 * t)
    phi = 0.5 + 0.4 * np.tanh((z[None, :] - zc[:, None]) / wid[:, None])
    dphi = 0.4 / wid[:, None] / np.cosh((z[None, :] - zc[:, None]) / wid[:, None]) ** 2
    gd = 30.0 + 4000.0 * z  # shear rate [s-1], u = 30 z + 2000 z^2 (gradient exact)
    u = np.broadcast_to(30.0 * z + 2000.0 * z**2, phi.shape)
    p = 40.0 + RHO * PHI_B * G * (H - z)
    dbar = phi * DS + (1 - phi) * DL
    I = gd * dbar / np.sqrt(p / RHO)
    mu = TRUE["mu1"] + (TRUE["mu2"] - TRUE["mu1"]) * I / (I + TRUE["I0"])
    S = (R - 1) + TRUE["cE"] * (1 - phi) * (R - 1) ** 2
    f = TRUE["cB"] * RHO * G * gd * dbar**2 * S / p
    D = TRUE["cA"] * gd * dbar**2
    q = -f * phi * (1 - phi) - D * dphi
    T_xz = mu * p
    if noise:
        T_xz = T_xz * (1 + noise * rng.normal(size=T_xz.shape))
        q = q + noise * np.abs(q).max() * rng.normal(size=q.shape)
    dims = ("time", "z")
    ds = xr.Dataset(
        {"phi_s": (dims, phi), "u": (dims, u), "w": (dims, 0 * u), "p": (dims, 0 * u + p),
         "T_xz": (dims, T_xz), "q_s_z": (dims, q), "solids_fraction": (dims, 0 * u + PHI_B)},
        coords={"z": z, "time": t},
        attrs={"d_s": DS, "d_l": DL, "grain_density": RHO, "gravity": G, "size_ratio": R},
    )
    # displacement variance 2 D lag per height bin, at the steady-window shear state
    zb = (np.arange(7) + 0.5) * DL
    lag = np.linspace(0.002, 0.1, 30)
    k = [int(np.argmin(np.abs(z - b))) for b in zb]
    D_bin = TRUE["cA"] * gd[k] * dbar[n_t // 2:, k].mean(axis=0) ** 2
    msd = 2 * D_bin[None, :] * lag[:, None]
    if noise:
        msd = msd * (1 + noise * rng.normal(size=msd.shape))
    ds = ds.assign_coords(lag=lag, z_msd=zb)
    ds["msd_z"] = (("lag", "z_msd"), msd)
    ds.attrs["msd_from_time"] = float(t[n_t // 2])
    return ds


def test_inertial_number_profile_is_that_of_the_exact_fields():
    """I(z) = gammadot dbar / sqrt(p/rho) of the steady window's mean fields, exactly.

    u = (30 z + 2000 z^2)/1.7 (the centred difference is exact for a quadratic; the
    shear of :func:`synthetic_fields` over 1.7, so that I crosses 0.1), dbar linear in
    phi (so the mean of the window's phi gives its mean dbar), and a pressure with a
    bump at 0.3 H (so that the smallest I is not at the lowest node) that varies in
    time (so that I of the mean fields differs from the mean of the instantaneous I).
    The interior is 1 d_l inside the wall and the layer's top H; the share of it within
    0.01-0.1 is counted on the exact profile.
    """
    ds = synthetic_fields()
    t, z = ds.time.values, ds.z.values
    bump = 1 + 2 * np.exp(-(((z - 0.3 * H) / (0.1 * H)) ** 2))
    in_time = 1 + 0.5 * np.sin(2 * t)
    ds["u"] = ds.u / 1.7
    ds["p"] = ds.p * bump[None, :] * in_time[:, None]
    prof = inertial_number_profile(ds, start=0.5)
    k0 = ds.sizes["time"] // 2
    phi = ds.phi_s.values[k0:].mean(axis=0)
    gd = (30.0 + 4000.0 * z) / 1.7
    p_mean = ds.p.values[k0:].mean(axis=0)
    exact = gd * (phi * DS + (1 - phi) * DL) / np.sqrt(p_mean / RHO)
    inside = prof["interior"]
    eps = 1e-9 * DL
    assert np.all(inside[(z > DL + eps) & (z < H - DL - eps)])
    assert not np.any(inside[(z < DL - eps) | (z > H - DL + eps)])
    np.testing.assert_allclose(prof["I"][inside], exact[inside], rtol=1e-12)
    # the mean of the instantaneous I is another profile: the test tells them apart
    mean_of_I = np.mean(gd * (ds.phi_s.values[k0:] * DS + (1 - ds.phi_s.values[k0:]) * DL)
                        / np.sqrt(ds.p.values[k0:] / RHO), axis=0)
    assert np.max(np.abs(mean_of_I[inside] / exact[inside] - 1)) > 1e-3
    lo, hi = SEGREGATION_LAW_RANGE
    share = np.mean((exact[inside] >= lo) & (exact[inside] <= hi))
    assert 0 < share < 1  # the profile crosses I = 0.1: the count is tested
    assert prof["share_in_law_range"] == share
    assert prof["min"] == pytest.approx(exact[inside].min(), rel=1e-12)
    assert prof["max"] == pytest.approx(exact[inside].max(), rel=1e-12)
    assert prof["median"] == pytest.approx(np.median(exact[inside]), rel=1e-12)
    assert prof["lowest"] == pytest.approx(exact[inside][0], rel=1e-12)
    assert prof["lowest"] > 1.2 * prof["min"]  # the bump: lowest and min are told apart
    np.testing.assert_allclose(prof["z_over_d_l"], z / DL, rtol=1e-12)


def test_inertial_number_profile_of_an_empty_interior_and_of_fields_without_stress():
    ds = synthetic_fields()
    prof = inertial_number_profile(ds, wall_margin=H)  # no node is 1 H inside the layer
    assert not prof["interior"].any()
    for key in ("min", "median", "max", "lowest", "share_in_law_range"):
        assert math.isnan(prof[key]), key
    for name in ("p", "T_xz"):
        with pytest.raises(InputError, match="no stress"):
            inertial_number_profile(ds.drop_vars(name))


def test_noise_free_fields_give_back_the_constants():
    ds = synthetic_fields()
    mu1, mu2, pts = fit_friction(ds)
    assert mu1.value == pytest.approx(TRUE["mu1"], rel=2e-3)
    assert mu2.value == pytest.approx(TRUE["mu2"], rel=2e-3)
    assert pts["I"].min() > 0
    cA, per_bin = fit_diffusivity(ds)
    # dbar of the bin comes from the steady-mean phi, the synthetic D from the mean dbar
    assert cA.value == pytest.approx(TRUE["cA"], rel=0.03)
    cB, cE = fit_segregation(ds, TRUE["cA"])
    assert cB.value == pytest.approx(TRUE["cB"], rel=0.01)
    assert cE.value == pytest.approx(TRUE["cE"], rel=0.02)
    # with cE held at its true value the one-regressor fit gives cB back
    cB1, cE1 = fit_segregation(ds, TRUE["cA"], cE=TRUE["cE"])
    assert cB1.value == pytest.approx(TRUE["cB"], rel=0.01)
    assert (cE1.value, cE1.n) == (TRUE["cE"], 0)
    # held at a wrong value, the fit moves cB the other way (it is not ignored)
    cB2, _ = fit_segregation(ds, TRUE["cA"], cE=2 * TRUE["cE"])
    assert cB2.value < 0.9 * TRUE["cB"]
    assert 0 < abs(regressor_correlation(ds)) < 1


def test_noisy_fields_bracket_the_true_constants():
    ds = synthetic_fields(noise=0.05, seed=4)
    m = measure_closures(ds)
    assert not m.cE_fixed  # the joint fit is resolved on these fields and kept
    for name in ("mu1", "mu2", "cB", "cE"):
        e = getattr(m, name)
        assert e.low < TRUE[name] < e.high, f"{name}: {e.text()}"
        assert e.half_width < 0.5 * abs(e.value)  # informative, not vacuous
    assert m.cA.low < TRUE["cA"] * 1.03 and TRUE["cA"] * 0.97 < m.cA.high
    # the paper's mu(I) is not the synthetic one: its misfit exceeds the fitted one
    assert m.rms_paper_mu > 2 * m.rms_fit_mu
    assert m.cB.paper == pytest.approx(0.3744)


def test_estimate_interval_is_student_t():
    e = Estimate.from_blocks([1.0, 2.0, 3.0])
    # t_{0.975, 2} = 4.3027, s = 1, n = 3
    assert e.value == 2.0
    assert e.half_width == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)
    assert math.isinf(Estimate.from_blocks([1.0]).high)
