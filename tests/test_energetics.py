"""Energy budgets: exact discrete identities at random states, closure on runs."""

import numpy as np
import pytest

from conftest import cached_run
from segen.cell.energetics import energies, energy_change, rate_vector, rates
from segen.cell.model import ShearCell
from segen.cell.simulation import simulate
from segen.cell.steady import steady_state
from segen.core.io import summary_of
from segen.laws.numbers import froude, stress_number
from segen.laws.parameters import PAPER_RUNS, paper_parameters

CASES = [dict(), dict(top="stress"), dict(pressure="lithostatic"), dict(chi_mu=-0.3),
         dict(segregation_velocity="constant", diffusivity="constant")]


def state(model, seed, monotone=False):
    rng = np.random.default_rng(seed)
    uh = rng.uniform(-0.2, 1.0, model.n_cells)
    if monotone:
        uh = np.sort(uh)
    return model.join(uh, rng.uniform(0.0, 1.0, model.n_cells))


@pytest.mark.parametrize("changes", CASES, ids=[str(c) or "default" for c in CASES])
@pytest.mark.parametrize("seed", range(3))
def test_instantaneous_identities_hold_at_random_states(changes, seed):
    prm = paper_parameters(0.8, 2.5, **changes)
    model = ShearCell(prm, 33)
    y = state(model, seed)
    dy = model.rhs(0.0, y)
    uh, phi = model.split(y)
    duh, dphi = model.split(dy)
    N, zh, Fr2 = model.n_cells, model.grid.centres / model.depth, froude(prm) ** 2
    # rates of change from the model's own rhs (chain rule on the discrete energies)
    dEgp = np.sum(zh * dphi) / N
    dEk = Fr2 * np.sum(uh * duh) / N
    dEks = Fr2 * np.sum(0.5 * uh * uh * dphi + phi * uh * duh) / N
    r = rates(model, y)
    assert r["Psi_gps"] - r["Psi_gpd"] == pytest.approx(dEgp, rel=1e-12)
    assert r["Sigma_k"] - r["Psi_mu"] == pytest.approx(dEk, rel=1e-12)
    lhs = r["Sigma_ks"] - r["Psi_mus"] + r["Psi_ks"] - r["Psi_kd"]
    assert lhs == pytest.approx(dEks, rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_friction_dissipation_is_non_negative(seed):
    for changes in CASES:
        model = ShearCell(paper_parameters(0.8, 2.5, **changes), 25)
        assert rates(model, state(model, seed))["Psi_mu"] >= 0.0


def test_energies_and_dimensional_forms_against_direct_integrals():
    ds = cached_run(0.8, 2.5)
    prm = paper_parameters(0.8, 2.5)
    m = prm.material
    rho_b, g, h = m.grain_density * m.solids_fraction, m.gravity, prm.depth
    dz = h / ds.sizes["z"]
    phi, u, z = ds.phi.values[-1], ds.u.values[-1], ds.z.values
    assert ds.E_gp_dim.values[-1] == pytest.approx(np.sum(rho_b * g * z * phi) * dz, rel=1e-12)
    assert ds.E_k_dim.values[-1] == pytest.approx(np.sum(0.5 * rho_b * u * u) * dz, rel=1e-12)
    assert ds.E_gp.values[-1] == pytest.approx(ds.E_gp_dim.values[-1] / (rho_b * g * h * h))
    # KE prefactor: Pi, not Fr^2 (they differ by p0 / (rho Phi u0^2) = 5 here)
    assert stress_number(prm) / froude(prm) ** 2 == pytest.approx(300 / (1500 * 0.04))


def test_steady_budgets_balance():
    ds = cached_run(0.8, 2.5)
    end = ds.isel(time=-1)
    assert float(end.Sigma_k) == pytest.approx(float(end.Psi_mu), rel=1e-7)
    # Psi_gps is negative and cancels Psi_gpd (which enters with a minus sign)
    assert float(end.Psi_gps) < 0 and float(end.Psi_gpd) < 0
    assert float(end.Psi_gps) == pytest.approx(float(end.Psi_gpd), rel=1e-5)
    assert np.all(ds.Psi_gps.values[1:] < 0)  # segregation always consumes GPE


def test_budget_residuals_are_small_and_shrink_with_the_tolerance():
    # Over the run (final) and at every output once the GPE has changed by more than
    # the solver resolves (th >= 10; before, phi changes ~1e-13 are below atol).
    final, worst = {}, {}
    names = ("budget_residual_gp", "budget_residual_k", "budget_residual_ks")
    for rtol in (1e-5, 1e-8):
        ds = cached_run(0.8, 2.5, 50, rtol=rtol)
        late = ds.time.values >= 10.0
        final[rtol] = [abs(float(ds[n].values[-1])) for n in names]
        worst[rtol] = [np.abs(ds[n].values[late]).max() for n in names]
        assert max(final[rtol]) < 1e-4 and max(worst[rtol]) < 1e-4
    for k in range(3):
        assert final[1e-8][k] < final[1e-5][k] / 10
        assert worst[1e-8][k] < worst[1e-5][k] / 10


def test_quadrature_of_terms_equals_energy_change_on_a_run():
    ds = cached_run(0.8, 2.5)
    dE = ds.E_gp.values - ds.E_gp.values[0]
    integral = ds.int_Psi_gps.values - ds.int_Psi_gpd.values
    assert np.abs(dE - integral).max() < 1e-6 * np.abs(dE).max()


def test_phase_time_of_the_reference_run():
    s = summary_of(cached_run(0.8, 2.5))
    # independent reference values: 14786 / 14689 / 14638 at 100 / 200 / 400 cells
    assert s["phase_time"] == pytest.approx(14689.0, abs=1.0)
    ds = cached_run(0.8, 2.5)
    # Psi_gpd is positive before the phase time and negative after it
    t = ds.time.values
    before = (t > 100) & (t < 0.9 * s["phase_time"])
    after = (t > 1.1 * s["phase_time"])
    assert np.all(ds.Psi_gpd.values[before] > 0) and np.all(ds.Psi_gpd.values[after] < 0)


@pytest.mark.slow
@pytest.mark.parametrize("n_cells, reference", [(100, 14786.0), (400, 14638.0)])
def test_phase_time_at_other_resolutions_matches_the_reference_values(n_cells, reference):
    # independent reference values at mu0 = 0.8, R = 2.5, given to 5 digits
    s = summary_of(cached_run(0.8, 2.5, n_cells))
    assert s["phase_time"] == pytest.approx(reference, abs=1.0)


def test_kinetic_energy_equilibrates_long_before_the_potential_energy():
    s = summary_of(cached_run(0.8, 2.5))
    assert s["ke_equilibrium_time"] < 10
    assert s["gpe_equilibrium_time"] > 1e3 * s["ke_equilibrium_time"]


@pytest.mark.parametrize("mu0,R", PAPER_RUNS)
def test_steady_Ri_and_M_at_400_cells_match_the_semi_analytic_state(mu0, R):
    s = summary_of(cached_run(mu0, R, 400))
    ss = steady_state(paper_parameters(mu0, R))
    assert s["Ri"] == pytest.approx(ss.Ri, rel=1e-4)
    assert s["M"] == pytest.approx(ss.M, abs=2e-4)


def test_rate_vector_matches_rates():
    model = ShearCell(paper_parameters(), 10)
    y = state(model, 9)
    v = rate_vector(model, y)
    r = rates(model, y)
    assert v[0] == r["Psi_gps"] and v[3] == r["Psi_mu"]
    assert energies(model, y).shape == (3,)


def test_energies_and_their_changes_against_direct_sums():
    model = ShearCell(paper_parameters(), 12)
    N = model.n_cells
    Y = np.array([state(model, s) for s in range(5)])
    uh, phi = Y[:, 0::2], Y[:, 1::2]
    zh = (np.arange(N) + 0.5) / N
    k = 0.5 * froude(model.parameters) ** 2 / N
    direct = np.stack([phi @ zh / N, k * np.sum(uh**2, axis=1), k * np.sum(phi * uh**2, axis=1)],
                      axis=1)
    np.testing.assert_allclose(energies(model, Y), direct, rtol=1e-14, atol=0)
    np.testing.assert_array_equal(energies(model, Y[2]), energies(model, Y)[2])
    # against one reference state and against one per row; exactly zero from itself
    for Y0, ref in ((Y[0], direct - direct[0]), (Y[::-1], direct - direct[::-1])):
        np.testing.assert_allclose(energy_change(model, Y, Y0), ref, rtol=0,
                                   atol=1e-14 * np.abs(direct).max())
    assert not energy_change(model, Y, Y).any()
    with pytest.raises(ValueError, match="neither one state nor one per state"):
        energy_change(model, Y, Y[:2])


def test_short_run_identity_through_time():
    ds = simulate(paper_parameters(0.8, 2.5), n_cells=30, t_max=5.0, rtol=1e-9)
    assert np.abs(ds.budget_residual_k.values).max() < 1e-6


def test_budget_table_names_every_computed_term_once():
    from segen.cell.energetics import RATES
    from segen.energy.table import SHEAR_CELL_BUDGETS

    names = [t.name for b in SHEAR_CELL_BUDGETS.values() for t in b.terms]
    assert sorted(names) == sorted(RATES)  # each term computed, each in one budget
    ds = cached_run(0.8, 2.5, 50, rtol=1e-5)
    # the rates against the paper's expressions, written out here by hand
    v = {k: ds[k].values for k in ds.data_vars}
    np.testing.assert_array_equal(v["dE_gp_dt"], v["Psi_gps"] - v["Psi_gpd"])
    np.testing.assert_array_equal(v["dE_k_dt"], v["Sigma_k"] - v["Psi_mu"])
    np.testing.assert_allclose(v["dE_ks_dt"],
                               v["Sigma_ks"] + v["Psi_ks"] - v["Psi_kd"] - v["Psi_mus"],
                               rtol=0, atol=1e-15 * np.abs(v["Sigma_ks"]).max())
    s = summary_of(ds)
    for b in SHEAR_CELL_BUDGETS.values():
        assert b.residual in s and b.residual in ds and f"{b.rate}_dim" in ds
        assert s[b.residual] == float(ds[b.residual].values[-1])
