"""The energy of the contacts: two-sphere collisions, then a sheared layer.

The collisions check the reconstruction of :mod:`segen.dem.energy` against exact
results before any layer is trusted: the energy the contact loses (its power minus the
change of the energy it stores, integrated over the collision) must equal the kinetic
energy the two grains lost, head-on and oblique (with rotation and Coulomb sliding);
head-on, the restitution must be the configured one (Tsuji's damping, for which LAMMPS
is given :func:`~segen.dem.energy.lammps_restitution`), and the loss must equal the
integral of ``eta_n v_n^2`` with Tsuji's ``eta_n`` (the damping recomputed from the law).
The restitution of Tsuji's damping is checked independently by integrating the Hertz
oscillator with scipy.

In a short sheared layer the dissipation that ``segen dem`` writes (from the balance of
the powers LAMMPS integrates at every step) is compared with the per-contact
reconstruction summed at every step in Python, and the grains' kinetic-energy budget
and the global balance must close.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from segen.dem.config import DemConfig, cell_numbers, config_from_dict
from segen.dem.energy import (
    PAIR_IDS,
    PAIR_LOCAL,
    ContactLaw,
    energy_budget,
    lammps_restitution,
    local_contacts,
    stored_energy,
    tsuji_alpha,
)
from segen.dem.run import open_lammps

E_MOD, NU, MU = 35000.0, 0.3, 0.5


def _restitution_of_hertz(c: float) -> float:
    """Head-on restitution of ``m* x'' = -K x^(3/2) - c sqrt(m* K) x^(1/4) x'`` (scipy)."""
    def rhs(t, y):
        x, v = y
        x = max(x, 0.0)
        return [v, -x**1.5 - c * x**0.25 * v]

    def apart(t, y):
        return y[0]

    apart.terminal, apart.direction = True, -1
    sol = solve_ivp(rhs, [0, 100], [0.0, 1.0], events=apart, rtol=1e-10, atol=1e-12,
                    max_step=0.01)
    return float(-sol.y_events[0][0][1])


@pytest.mark.parametrize("e", [0.3, 0.5, 0.9])
def test_tsuji_damping_gives_its_restitution(e):
    """Tsuji's ``eta_n = sqrt(2) alpha(e) sqrt(m* F/delta)`` gives ``e`` (ODE, scipy)."""
    assert _restitution_of_hertz(math.sqrt(2) * tsuji_alpha(e)) == pytest.approx(e, abs=2e-3)
    e_l = lammps_restitution(e)
    assert tsuji_alpha(e_l) == pytest.approx(math.sqrt(2) * tsuji_alpha(e), rel=1e-12)


def _collide(e: float, offset: float, spin: float, dt: float = 1e-5):
    """Two grains (d 0.5 and 0.45) collide at relative speed 2 in x, ``offset`` in y.

    Returns the kinetic energies before and after, the velocities after (by id), the
    loss reconstructed per contact and step (trapezoidal), and the integral of
    ``eta_n v_n^2``.
    """
    law = ContactLaw(E_MOD, NU, e, MU)
    d1, d2 = 0.5, 0.45
    lmp = open_lammps()
    try:
        lmp.commands_string(f"""
units lj
atom_style sphere
atom_modify map array
boundary p p f
newton off
comm_modify vel yes
region box block -3 3 -3 3 -3 3 units box
create_box 1 box
create_atoms 1 single {-d1 / 2 - 0.002!r} 0 0 units box
create_atoms 1 single {d2 / 2 + 0.002!r} {offset!r} 0 units box
set atom 1 diameter {d1!r}
set atom 2 diameter {d2!r}
set type 1 density 1.0
pair_style granular
pair_coeff * * hertz/material {E_MOD!r} {lammps_restitution(e)!r} {NU!r} tangential \
mindlin NULL 1.0 {MU!r} damping tsuji
neighbor 0.2 bin
group a id 1
group b id 2
velocity a set 1.0 0 0 units box
velocity b set -1.0 0 0 units box
set atom 1 omega 0 0 {spin!r}
fix 1 all nve/sphere
timestep {dt!r}
{PAIR_LOCAL}
{PAIR_IDS}
run 0
""")

        def kinetic():
            v = lmp.numpy.extract_atom("v")
            w = lmp.numpy.extract_atom("omega")
            m = lmp.numpy.extract_atom("rmass")
            r = lmp.numpy.extract_atom("radius")
            return float(0.5 * np.sum(m[:, None] * v**2)
                         + 0.5 * np.sum(0.4 * m * r**2 * np.sum(w**2, axis=1)))

        k0 = kinetic()
        lost = damped = 0.0
        p_prev = u_prev = q_prev = None
        touched = False
        for _ in range(200000):
            lmp.command("run 1 pre no post no")
            s = stored_energy(lmp, law)
            t = local_contacts(lmp, law)
            q = float(t["eta_n"][0] * t["v_n"][0] ** 2) if t is not None else 0.0
            if p_prev is not None:
                # D = -(contact power) - dU/dt, integrated with the trapezoidal rule
                lost += -0.5 * (s["power"] + p_prev) * dt - (s["U_el"] - u_prev)
                damped += 0.5 * (q + q_prev) * dt
            p_prev, u_prev, q_prev = s["power"], s["U_el"], q
            touched |= s["n"] > 0
            if touched and s["n"] == 0:
                break
        else:
            raise AssertionError("the grains did not separate")
        k1 = kinetic()
        ids = lmp.numpy.extract_atom("id")
        v = np.array(lmp.numpy.extract_atom("v"))[np.argsort(ids)]
    finally:
        lmp.close()
    return k0, k1, v, lost, damped


@pytest.mark.parametrize("e", [0.3, 0.5, 0.9])
def test_head_on_collision(e):
    k0, k1, v, lost, damped = _collide(e, offset=0.0, spin=0.0)
    # the configured restitution (relative approach speed 2)
    assert (v[1, 0] - v[0, 0]) / 2.0 == pytest.approx(e, abs=2e-3)
    # the loss reconstructed from the contact equals the kinetic energy lost
    assert lost == pytest.approx(k0 - k1, rel=1e-3)
    # and equals the damping work of Tsuji's law: no other loss head-on
    assert damped == pytest.approx(k0 - k1, rel=1e-3)


@pytest.mark.parametrize("offset, spin", [(0.2, 0.0), (0.35, 3.0)])
def test_oblique_collision(offset, spin):
    """Oblique, with friction (and a spinning grain: sliding); energy lost = KE lost."""
    k0, k1, v, lost, damped = _collide(0.5, offset=offset, spin=spin)
    assert k0 - k1 > 0.05 * k0
    assert lost == pytest.approx(k0 - k1, rel=1e-3)
    # the tangential force takes energy too: more than the normal damping alone
    assert damped < lost


# ---- the budget of a sheared layer ----------------------------------------------------
LAYER = {"grains": {"size_ratio": 1.5, "polydispersity": 0.1},
         "cell": {"gap": 4.0, "lateral_x": 5.0, "lateral_y": 5.0, "inertial_number": 0.3},
         "run": {"strain": 2.0, "settle_time": 4.0, "compact_time": 4.0, "plate_every": 50,
                 "energy_every": 200, "restart_every": 5, "dump_every_strain": 1.0}}


@pytest.fixture(scope="module")
def layer_run(tmp_path_factory):
    from segen.dem.run import read_table, run_dem

    out = tmp_path_factory.mktemp("energy") / "run"
    cfg = config_from_dict(LAYER)
    run_dem(cfg, out)
    return cfg, out, read_table(out / "energy.txt")


def test_layer_ke_budget_closes(layer_run):
    cfg, out, table = layer_run
    n = cell_numbers(cfg)
    steps = table["step"]
    assert np.array_equal(steps, np.arange(0, n.shear_steps + 1, n.energy_every))
    b = energy_budget(table)
    assert abs(b["t_value"]) < 3
    # the global balance: work in minus the change of kinetic, gravitational and
    # elastic energy is the dissipation, to 1e-3 of the work
    assert b["dissipated"] == pytest.approx(b["dissipated_global"], rel=1e-3)
    assert 0.5 * b["work_in"] < b["dissipated"] < b["work_in"] * 1.01
    assert np.all(table["P_wall"][1:] == 0.0)  # the wall is at rest
    assert np.all(table["U_el"] > 0)


def test_layer_budgets_through_the_atlas_pipeline(layer_run, tmp_path, capsys):
    """The same run through ``segen coarse-grain`` and ``segen dem-atlas``.

    Both grain budgets close within 3 standard errors in the atlas's numbers; its plate
    work per unit area equals the plate's force times its speed from ``plate.txt`` (an
    independent record of the same power) to 2 %; the mean-field dissipation of the
    coarse-grained fields is positive and less than what the contacts dissipate.
    """
    import json

    from segen.cli.main import main
    from segen.dem.energetics import grain_budgets, grain_scales
    from segen.dem.run import read_table

    cfg, out, table = layer_run
    b = grain_budgets(table)
    assert b["ke"]["closes"] and b["gpe"]["closes"]
    assert b["ke"]["residual"] == energy_budget(table)["residual"]
    fields = out / "fields.nc"
    if not fields.exists():
        assert main(["coarse-grain", str(out / "dumps" / "particles.dump"), "-o",
                     str(fields)]) == 0
    rep = tmp_path / "atlas"
    assert main(["dem-atlas", str(out), "-o", str(rep), "--no-continuum", "-q"]) == 0
    assert "KE budget t = " in capsys.readouterr().out
    atlas = json.loads((rep / "atlas.json").read_text())
    r = atlas["runs"][0]
    assert r["budgets"]["ke"]["closes"] and r["budgets"]["gpe"]["closes"]
    assert r["budgets"]["ke"]["t_value"] == pytest.approx(b["ke"]["t_value"], rel=1e-12)
    run = json.loads((out / "run.json").read_text())
    sc = grain_scales(run)
    plate = read_table(out / "plate.txt")
    import xarray as xr

    with xr.open_dataset(fields) as ds:
        t0 = float(ds.time.values[min(int(0.5 * ds.sizes["time"]), ds.sizes["time"] - 1)])
    sel = plate["time"] >= t0 / sc["time"]
    plate_power = float(np.mean(-plate["fx"][sel] * plate["vx_plate"][sel]))
    fe = r["fields"]
    assert fe["P_plate"] == pytest.approx(plate_power / sc["area"] * sc["power_area"],
                                          rel=2e-2)
    assert 0 < fe["Psi_mu_layer"] < fe["D_contacts"]
    prof = r["inertial_number"]
    assert 0 < prof["min"] <= prof["median"] <= prof["max"]
    text = (rep / "report.md").read_text()
    assert "## Where the runs sit in the inertial number" in text
    # no segen dem-compare here: the continuum's distance is said to be missing
    assert r["continuum_distance"] is None and "No run has `compare.json`." in text
    assert not (rep / "figures" / "continuum_distance.png").exists()
    for name in ("report.md", "report.html", "figures/figure3.png",
                 "figures/dissipation.png", "figures/phases.png",
                 "figures/inertial_number.png"):
        assert (rep / name).exists(), name
    # a folder without energy.txt is left out and named; nothing complete: exit 2
    other = tmp_path / "other"
    other.mkdir()
    (other / "run.json").write_text("{}")
    assert main(["dem-atlas", str(other), "-o", str(tmp_path / "none"), "-q"]) == 2
    assert "no run folder with run.json, energy.txt, fields.nc" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_layer_dissipation_against_the_contacts_step_by_step(layer_run):
    """The interval dissipation of energy.txt against the per-contact reconstruction.

    The state at the end of the run is taken again (same input, same machine: LAMMPS is
    deterministic on one rank), and the next 400 steps are stepped one at a time: the
    sum over contacts of ``-power`` minus the change of the stored energy, integrated
    with the trapezoidal rule, must equal the intervals' ``D_contacts`` from the
    balance of the powers over the grains, to 3 % (measured: 1.3 %; ``single()``
    evaluates the damping and the Coulomb cap with the end-of-step velocities, the
    force LAMMPS applied with the half-step ones).
    """
    from segen.dem.lammps_input import ENERGY_FIX_SUM, lammps_input
    from segen.dem.run import _split_input

    cfg, out, _ = layer_run
    n = cell_numbers(cfg)
    law = ContactLaw(n.youngs_modulus, cfg.poisson_ratio, cfg.restitution, cfg.friction)
    head, _, _ = _split_input(lammps_input(cfg))
    lmp = open_lammps(["-screen", "none", "-log", "none", "-var", "dir", str(out / "again")])
    (out / "again" / "dumps").mkdir(parents=True)
    try:
        lmp.commands_string(head + "\nrun 0 post no\n")
        s0 = stored_energy(lmp, law)
        p_prev, lost = s0["power"], 0.0
        dt = n.timestep
        u_prev = s0["U_el"]
        d_rows = []
        for k in range(2 * n.energy_every):
            lmp.command("run 1 pre no post no")
            s = stored_energy(lmp, law)
            lost += -0.5 * (s["power"] + p_prev) * dt - (s["U_el"] - u_prev)
            p_prev, u_prev = s["power"], s["U_el"]
            if (k + 1) % n.energy_every == 0:
                means = [lmp.extract_fix(ENERGY_FIX_SUM, 0, 1, i) for i in range(4)]
                d_rows.append((lost, means, s["U_el"]))
                lost = 0.0
    finally:
        lmp.close()
    u = [s0["U_el"]] + [r[2] for r in d_rows]
    for k, (recon, means, _) in enumerate(d_rows):
        span = n.energy_every * dt
        balance = (means[0] + means[1] - means[3]) * span - (u[k + 1] - u[k])
        assert recon == pytest.approx(balance, rel=3e-2)


def test_polydisperse_diameters_and_masses(layer_run):
    from segen.dem.dump import read_dump

    cfg, out, _ = layer_run
    n = cell_numbers(cfg)
    snap = read_dump(out / "dumps" / "particles.dump")[0]
    d, m, typ = snap["diameter"], snap["mass"], snap["type"]
    for t, dn, count in ((3, n.d_small, n.n_small), (4, 1.0, n.n_large)):
        ds = np.sort(d[typ == t])
        u = (2 * np.arange(count) + 1) / count - 1
        assert np.allclose(ds, dn * (1 + cfg.polydispersity * u), rtol=1e-8)
    assert np.allclose(m, math.pi / 6 * d**3, rtol=1e-8)  # density 1
    assert n.volume_grains == pytest.approx(float(np.sum(math.pi / 6 * d**3)), rel=1e-8)


def test_time_step_from_the_smallest_grains_at_the_largest_force():
    """The contact time of two of the smallest grains at (P0 + W) d_min^2, from Hertz."""
    for pd in (0.0, 0.2):
        cfg = DemConfig(polydispersity=pd)
        n = cell_numbers(cfg)
        d = n.d_small * (1 - pd)
        e_star = n.youngs_modulus / (2 * (1 - cfg.poisson_ratio**2))
        force = (n.pressure + n.weight_per_area) * d**2
        delta = (force / (4 / 3 * e_star * math.sqrt(d / 4))) ** (2 / 3)
        k = 2 * e_star * math.sqrt(d / 4 * delta)  # dF/ddelta of Hertz's law
        m_star = math.pi / 6 * d**3 / 2
        assert n.timestep == pytest.approx(math.pi * math.sqrt(m_star / k) / 25, rel=1e-12)
    # smaller grains and a heavier load: a shorter step than at P0 d_s^2
    assert cell_numbers(DemConfig(polydispersity=0.2)).timestep < \
        cell_numbers(DemConfig()).timestep
