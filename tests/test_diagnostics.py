"""The profile observer's resolved Reynolds stress, on velocities whose covariance is known."""

import numpy as np
import pytest

from jaxsph import diagnostics as dg
from jaxsph.physics.rates import Rates
from jaxsph.state import FLUID, State, Tags


def test_reynolds_stress_is_minus_the_velocity_covariance_per_bin():
    """Bin 0 holds u = 0.3 + 0.02 s, w = -0.01 s with s = +-1 (covariance -2e-4, so the stress
    -<u'w'> is +2e-4); bin 1 holds uncorrelated fluctuations (stress 0). Two updates of unequal
    dt weights must give the same result, the weights being the same in every bin."""
    depth, n_bins = 0.04, 2
    obs = dg.ProfileObserver(n_bins=n_bins, z_extent=1.0)
    s = np.array([1.0, -1.0, 1.0, -1.0])
    z = np.r_[np.full(4, 0.005), np.full(4, 0.03)]
    u = np.r_[0.3 + 0.02 * s, 0.5 + 0.02 * s]
    w = np.r_[-0.01 * s, 0.01 * np.array([1.0, 1.0, -1.0, -1.0])]
    n = z.size
    state = State(pos=np.stack([np.linspace(0, 0.07, n), z], 1), vel=np.stack([u, w], 1),
                  rho=np.full(n, 1000.0))
    tags = Tags(kind=np.full(n, FLUID, np.int32), active=np.ones(n, bool))
    zero = np.zeros(n)
    rates = Rates(drho=zero, acc=np.zeros((n, 2)), nu_t=zero, grad_u=np.zeros((n, 4)),
                  tau=np.zeros((n, 3)), drag=np.zeros((n, 2)))

    class P:  # the only parameters the observer reads
        pass

    params = P()
    params.depth, params.length = depth, 0.08
    acc = obs.init(state, tags, params)
    for dt in (1e-3, 3e-3):
        acc = obs.update(acc, state, tags, params, rates, dt, 0.0)
    prof = dg.profiles(acc, params, obs)
    assert prof["reynolds_xz"][0] == pytest.approx(2e-4, rel=1e-5)
    assert abs(prof["reynolds_xz"][1]) < 1e-9
    np.testing.assert_allclose(prof["u"], [0.3, 0.5], rtol=1e-6)


def test_steady_test_windows_end_at_the_last_time():
    """A 10 % drop in the last 4.5 s of a 40 s series must fail the 2 % test with 5 s windows
    (windows counted from the start would end at 35.2 s and miss it); a flat series passes."""
    t = np.arange(1, 201) * 0.2
    v = np.where(t > 35.5, 0.9, 1.0)
    steady, _, changes = dg.steady_state(t, v, 5.0)
    assert not steady and changes[-1] > 0.05
    steady, t_steady, _ = dg.steady_state(t, np.ones_like(t), 5.0)
    assert steady and t_steady == pytest.approx(15.0)


@pytest.mark.parametrize("turbulence", ["none", "mixing-length"])
def test_plane_shear_stress_of_a_lattice_in_simple_shear(turbulence):
    """u = gamma z on the lattice: across mid-depth planes the laminar pair stress is nu_0 gamma
    (SPH on a lattice, to a few per cent), the SPS pair stress is the particles' own tau_xz /
    rho there, and pressure carries none (its pair forces cancel by the lattice's symmetry);
    the weight above a plane is g sin(theta) times the water above it."""
    import jax
    from conftest import SMALL_CHANNEL

    import jaxsph
    from jaxsph import neighbors
    from jaxsph.physics.rates import compute_rates, plane_shear_stress

    gamma = 5.0
    scene = jaxsph.channel(**SMALL_CHANNEL, velocity=lambda z: gamma * z, turbulence=turbulence,
                           scheme="k17")  # pairwise forces (layer_shear_stress: any scheme)
    s, t, p, cfg = scene.state, scene.tags, scene.params, scene.cfg
    nbrs = jax.jit(neighbors.build, static_argnums=3)(s.pos, t.active, p.length, cfg)
    planes = np.array([0.017, 0.021, 0.025])  # between rows, away from bed and surface
    out = jax.jit(plane_shear_stress, static_argnums=4)(s, t, nbrs, p, cfg, planes)
    lam = np.asarray(out["laminar"])
    np.testing.assert_allclose(lam, 1e-6 * gamma, rtol=0.05)
    rates = jax.jit(compute_rates, static_argnums=4)(s, t, nbrs, p, cfg)
    z = np.asarray(s.pos[:, 1])
    fluid = np.asarray(t.kind) == 0
    sps = np.asarray(out["sps"])
    for z0, got in zip(planes, sps, strict=True):
        near = fluid & (np.abs(z - z0) < SMALL_CHANNEL["dp"])  # the two rows beside the plane
        want = float(np.mean(np.asarray(rates.tau[:, 1])[near]))
        if turbulence == "none":
            assert want == 0 and got == 0
        else:
            assert got == pytest.approx(want, rel=0.1) and want > 10 * 1e-6 * gamma
    assert np.max(np.abs(np.asarray(out["pressure"]))) < 1e-3 * np.min(lam)
    g_x = 9.81 * np.sin(np.arctan(SMALL_CHANNEL["slope"]))
    depth_above = SMALL_CHANNEL["depth"] - SMALL_CHANNEL["dp"] * np.floor(planes / 0.004)
    np.testing.assert_allclose(np.asarray(out["weight_above"]), g_x * depth_above, rtol=1e-6)
