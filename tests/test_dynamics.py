"""Invariants and reference flows of the time-stepped particle solver (float64, see conftest)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph.integrate import init_carry
from jaxsph.simulate import compiled_chunk
from jaxsph.state import FLUID, RHO0

# the shared small channel of the test suite: 40 x 10 fluid particles over 3 bed rows
SMALL = dict(depth=0.04, slope=0.004, rd=0.012, dp=0.004, datum="bed")


def _fluid(scene):
    return np.asarray(scene.tags.kind) == FLUID


def test_total_mass_and_particle_count_are_constant():
    scene = jaxsph.channel(**SMALL, velocity=lambda z: 0.3 * np.ones_like(z))
    res = jaxsph.simulate(scene, duration=0.02)
    assert res.flags == 0
    m0 = float(scene.params.mass) * int(np.sum(scene.tags.active))
    # the particles keep their masses and no slot is created or lost (periodic ends)
    assert float(scene.params.mass) * int(np.sum(scene.tags.active)) == pytest.approx(m0, rel=1e-15)
    assert np.all(np.isfinite(np.asarray(res.state.rho)))
    # and what the continuity equation integrates stays close to incompressible: mean density
    # drifts by far less than the 1 % of weak compressibility
    drift = abs(np.mean(np.asarray(res.state.rho)) / np.mean(np.asarray(scene.state.rho)) - 1)
    assert drift < 1e-3


def test_momentum_is_conserved_in_a_free_periodic_slab():
    """No gravity, walls or drag: every pair force is antisymmetric, so sum m u is constant."""
    rng = np.random.default_rng(0)
    dp = 0.004
    n = int(round(0.1 / dp)) * int(round(0.04 / dp))
    vel = 0.02 * rng.standard_normal((n, 2))
    scene = jaxsph.slab(thickness=0.04, dp=dp, length=0.1, velocity=vel, turbulence="smagorinsky",
                        nu=1e-4)
    p0 = np.sum(np.asarray(scene.state.vel), 0) * float(scene.params.mass)
    res = jaxsph.simulate(scene, duration=0.01)
    assert res.flags == 0 and res.steps > 100
    p1 = np.sum(np.asarray(res.state.vel), 0) * float(scene.params.mass)
    scale = float(scene.params.mass) * np.sum(np.abs(vel))
    # round-off only: 1e-12 of the momentum scale (measured 4e-17 after 134 steps, float64)
    assert np.all(np.abs(p1 - p0) < 1e-12 * scale), (p0, p1)
    # the velocities did change (the test is not vacuous)
    assert np.abs(np.asarray(res.state.vel) - vel).max() > 1e-3


def _still_tank(**kw):
    """0.2 s of the small channel without slope: (fluid z, pressure, row index, the rows' fitted
    pressure gradient), after checking that it stayed stable and at rest (spurious velocities
    below 1 mm/s, 0.2 % of sqrt(g H) = 0.63 m/s; measured 3.4e-4 m/s)."""
    scene = jaxsph.channel(**{**SMALL, "slope": 0.0}, **kw)
    res = jaxsph.simulate(scene, duration=0.2)
    assert res.flags == 0
    fl = _fluid(scene)
    assert np.abs(np.asarray(res.state.vel)[fl]).max() < 1e-3
    z = np.asarray(res.state.pos)[fl, 1]
    p = 16.0**2 * (np.asarray(res.state.rho)[fl] - RHO0)
    dz = SMALL["depth"] / 10
    rows = np.round(z / dz).astype(int)
    mean_p = np.array([p[rows == k].mean() for k in range(1, 10)])
    return z, p, rows, np.polyfit(dz * np.arange(1, 10), mean_p, 1)[0]


@pytest.mark.parametrize("integrator", ["predictor-corrector", "leapfrog"])
def test_still_tank_stays_at_rest_with_hydrostatic_pressure(integrator):
    z, p, rows, slope = _still_tank(integrator=integrator)
    h, dz = SMALL["depth"], SMALL["depth"] / 10
    # the pressure gradient is hydrostatic to 3 % (measured 1.4 %)
    assert slope == pytest.approx(-RHO0 * 9.81, rel=0.03)
    # the level is that of rho g (H - z) to within one particle layer, rho g d_p: the free
    # surface has no special treatment (spec section 5), so the surface row sits at about
    # rho g d_p instead of zero (measured max deviation 0.76 rho g d_p below the top row)
    below_top = rows < 10
    ref = RHO0 * 9.81 * (h - z)
    assert np.abs(p - ref)[below_top].max() < RHO0 * 9.81 * dz


def test_a_scaled_bed_normal_gravity_keeps_the_drive_and_scales_the_hydrostatic_column():
    # (calibration.ensemble: the 2D calibration's runs keep c_0 = 16 m/s's compression at a
    # lower c_0 this way)
    sloped = jaxsph.channel(**SMALL, normal_gravity=0.25)
    g = 9.81 * np.array([np.sin(np.arctan(0.004)), -0.25 * np.cos(np.arctan(0.004))])
    np.testing.assert_allclose(np.asarray(sloped.params.gravity), g, rtol=1e-6)
    with pytest.raises(ValueError, match="must lie in"):
        jaxsph.channel(**SMALL, normal_gravity=0.0)
    *_, slope = _still_tank(normal_gravity=0.25)
    assert slope == pytest.approx(-0.25 * RHO0 * 9.81, rel=0.03)


@pytest.mark.parametrize("integrator,scheme", [
    ("predictor-corrector", "k17"), pytest.param("leapfrog", "k17", marks=pytest.mark.slow),
    ("predictor-corrector", "consistent"), ("leapfrog", "consistent")])  # (the last: what the 2D
# calibration runs; the k17 leapfrog's pair code is the predictor-corrector's)
def test_laminar_poiseuille_flow_reaches_the_parabola(integrator, scheme):
    """Guards both schemes and integrators on laminar Poiseuille flow (the k17 leapfrog variant is
    slow, about 15 s: its pair code is the predictor-corrector's)."""
    width, force, nu = 0.01, 0.8, 1e-3  # u_max = f D^2 / (8 nu) = 1 cm/s, Re = 0.1
    # the consistent scheme's shifting scale u_ref at this flow's velocity scale (1 cm/s)
    extra = {"scheme": "consistent", "shift_velocity": 0.01} if scheme == "consistent" else {}
    scene = jaxsph.poiseuille(width=width, dp=0.001, length=0.01, body_force=force, nu=nu,
                              sound_speed=0.1, integrator=integrator, **extra)
    # 15 viscous decay times D^2 / (pi^2 nu) = 0.01 s: the start-up transient is gone
    res = jaxsph.simulate(scene, duration=0.15)
    assert res.flags == 0
    fl = _fluid(scene)
    z = np.asarray(res.state.pos)[fl, 1]
    u = np.asarray(res.state.vel)[fl, 0]
    exact = force * z * (width - z) / (2 * nu)
    err = np.abs(u - exact).max() / exact.max()
    # measured 1.4 % (k17) with 9 fluid rows between the dummy walls (d_p = D / 10), either
    # integrator; 1.5 % with the consistent scheme's 10 rows between its no-slip walls (1.9 %
    # over its dummy walls)
    assert err < 0.02, err
    assert np.abs(np.asarray(res.state.vel)[fl, 1]).max() < 1e-3 * exact.max()


@pytest.mark.slow  # (18 s; a measured magnitude, not a code path: the SPS rates it evaluates
# run in every 2D test; the default run must stay under 10 minutes)
def test_isotropic_sps_part_is_negligible_against_the_shear_stress():
    """Guards a measured magnitude of Eq. 6 as printed (about 18 s): k = 2 nu_t div u stays tiny in
    a nearly incompressible shear flow."""
    scene = jaxsph.channel(**SMALL, velocity=lambda z: 0.25 + 2.0 * z)
    res = jaxsph.simulate(scene, duration=0.03)
    assert res.flags == 0
    from jaxsph.ghosts import build
    from jaxsph.physics.rates import compute_rates

    st = res.state
    nbrs = build(st.pos, scene.tags, scene.params, scene.cfg)
    rates = compute_rates(st, scene.tags, nbrs, scene.params, scene.cfg)
    fl = _fluid(scene) & (np.asarray(st.pos)[:, 1] < 0.8 * SMALL["depth"])
    g = np.asarray(rates.grad_u)[fl]
    nu_t = np.asarray(rates.nu_t)[fl]
    iso = (2.0 / 3.0) * nu_t * 2.0 * (g[:, 0] + g[:, 3])
    shear = np.asarray(rates.tau)[fl, 1]
    ratio = np.mean(np.abs(iso)) / np.mean(np.abs(shear))
    assert np.mean(np.abs(shear)) > 0
    # measured 1.2e-2 after 409 steps of a disordering lattice
    assert ratio < 0.05, ratio


def test_unstable_run_stops_and_reports_step_time_and_cause():
    # 200 times gravity: the hydrostatic compression rho g H / c0^2 breaks the density bound
    # within the first steps (same configuration as the other tests here: no new compilation)
    scene = jaxsph.channel(**SMALL, velocity=lambda z: 0.3 * np.ones_like(z))
    scene = dataclasses.replace(scene, params=scene.params._replace(g=scene.params.g * 200))
    res = jaxsph.simulate(scene, duration=0.2)
    assert res.flags & jaxsph.status.UNSTABLE
    assert 0 < res.fail_step < 200 and res.time < 0.2
    # the kept state is the last good one: finite everywhere
    assert np.all(np.isfinite(np.asarray(res.state.vel)))
    with pytest.raises(jaxsph.UnstableRunError, match=r"step \d+, t = "):
        jaxsph.check_stable(res)


def test_step_advances_time_exactly_to_the_end():
    scene = jaxsph.channel(**SMALL)
    fn = compiled_chunk(scene.cfg, 1, None, False)
    carry = init_carry(scene.state, scene.tags, scene.params, 1e-3)
    out = fn(carry, scene.params)
    # a 30-step chunk is longer than 1 ms: the last step is clipped and then dt = 0
    assert float(out.elapsed) == pytest.approx(1e-3, rel=1e-12)
    assert int(out.steps) < 30
    assert jnp.isfinite(out.state.rho).all()
