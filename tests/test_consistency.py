"""The consistent 2D scheme (Config.scheme = "consistent", spec section 10) and its parts:
surface ghosts, corrected gradients, density diffusion, shifting (float64, see conftest).

The scenes share the suite's small channel (40 x 10 fluid particles at d_p = 4 mm)."""

import jax
import numpy as np
import pytest
from conftest import SMALL_CHANNEL

import jaxsph
from jaxsph import ghosts, status
from jaxsph.physics.rates import acceleration_terms, compute_rates, layer_shear_stress
from jaxsph.scenes import film, film_mean_velocity, film_solution
from jaxsph.state import FLUID, GHOST, RHO0

STILL = {**SMALL_CHANNEL, "slope": 0.0}
_rates = jax.jit(compute_rates, static_argnums=4)
_build = jax.jit(ghosts.build, static_argnums=3)


def _fluid(scene):
    return (np.asarray(scene.tags.kind) == FLUID) & np.asarray(scene.tags.active)


def _rates_of(scene, state=None):
    state = scene.state if state is None else state
    nbrs = _build(state.pos, scene.tags, scene.params, scene.cfg)
    assert int(nbrs.flags) == 0
    return _rates(state, scene.tags, nbrs, scene.params, scene.cfg), nbrs


def test_ghosts_mirror_every_fluid_particle_within_the_cutoff_of_the_surface():
    scene = jaxsph.channel(**STILL, scheme="consistent", jitter=0.3)
    s, t, p, cfg = scene.state, scene.tags, scene.params, scene.cfg
    nbrs = _build(s.pos, t, p, cfg)
    z_s = float(ghosts.surface_elevation(p.depth, cfg.dp, cfg.noslip))
    # over the no-slip wall (the default) the water fills (0, H]; over the dummy wall the top
    # row sits at H and the mirror at H + dz / 2
    assert cfg.noslip and z_s == pytest.approx(0.040)
    assert float(ghosts.surface_elevation(p.depth, cfg.dp, False)) == pytest.approx(0.042)
    src = np.asarray(nbrs.ghost_src)[np.asarray(nbrs.ghost_active)]
    z = np.asarray(s.pos[:, 1])
    near = np.flatnonzero(_fluid(scene) & (z > z_s - cfg.cutoff))
    assert sorted(src.tolist()) == sorted(near.tolist())
    ext, tags = ghosts.extend(s, t, nbrs, p, cfg)
    g = np.asarray(tags.kind) == GHOST
    np.testing.assert_allclose(np.asarray(ext.pos)[g, 1], 2 * z_s - z[np.asarray(nbrs.ghost_src)])
    # pressure odd about the surface
    np.testing.assert_allclose(np.asarray(ext.rho)[g] - RHO0,
                               -(np.asarray(s.rho)[np.asarray(nbrs.ghost_src)] - RHO0))


def test_too_few_ghost_slots_are_flagged_and_grown():
    scene = jaxsph.channel(**STILL, scheme="consistent")
    small = scene.cfg.replace(ghost_capacity=40)  # 40 columns need about 3 rows of ghosts
    nbrs = _build(scene.state.pos, scene.tags, scene.params, small)
    assert int(nbrs.flags) & status.GHOST_OVERFLOW
    assert not int(_build(scene.state.pos, scene.tags, scene.params, scene.cfg).flags)
    grown = jaxsph.grow(small, None, status.GHOST_OVERFLOW)  # what the host does on the flag
    assert grown.ghost_capacity > 40


def test_corrected_pressure_gradient_is_exact_for_hydrostatic_pressure_on_disordered_particles():
    """The hydrostatic density on a 0.3 d_p-disordered arrangement at rest: the corrected
    difference form gives no horizontal force (it is exact for a linear pressure), while the
    reference study's symmetric form gives a residue far above g S0 (0.04 m/s^2 here)."""
    acc_x = {}
    for scheme in ("k17", "consistent"):
        scene = jaxsph.channel(**STILL, scheme=scheme, jitter=0.3, max_neighbors=32)
        rates, _ = _rates_of(scene)
        acc_x[scheme] = np.asarray(rates.acc)[_fluid(scene), 0]
    rms = {k: float(np.sqrt(np.mean(a * a))) for k, a in acc_x.items()}
    # measured: k17 2.3 m/s^2 (with its unmirrored surface), consistent 1e-12 m/s^2
    assert rms["k17"] > 0.5, rms
    assert rms["consistent"] < 1e-9, rms


def test_extrapolated_bed_density_is_the_hydrostatic_density_under_any_arrangement():
    """bed_density = "extrapolated": under a hydrostatic fluid on a 0.3 d_p-disordered
    arrangement every bed particle within reach of the fluid takes the hydrostatic density of
    its own elevation, whatever density it had (each fluid neighbour's density carried down
    hydrostatically is that same value, so the Shepard average is exact), and the fluid then
    feels no horizontal force; the dynamic bed keeps what it had."""
    from jaxsph.physics.rates import drift_rates

    out = {}
    for bed in ("dynamic", "extrapolated"):
        scene = jaxsph.channel(**STILL, scheme="consistent", jitter=0.3, max_neighbors=32,
                               bed_density=bed)
        kind = np.asarray(scene.tags.kind)
        rho = np.where(kind == jaxsph.BED, RHO0, np.asarray(scene.state.rho))  # bed: reset
        state = scene.state._replace(rho=jax.numpy.asarray(rho))
        nbrs = _build(state.pos, scene.tags, scene.params, scene.cfg)
        rho_new, rates = jax.jit(drift_rates, static_argnums=4)(
            state, scene.tags, nbrs, scene.params, scene.cfg, 0.0)
        out[bed] = (np.asarray(rho_new), np.asarray(rates.acc)[_fluid(scene), 0], kind,
                    np.asarray(state.pos)[:, 1])
    rho_new, acc_x, kind, z = out["extrapolated"]
    reach = (kind == jaxsph.BED) & (z > -0.008)  # the top two bed rows: within 2h of fluid
    # hydrostatic to the mirror plane, z_s = H over the no-slip wall (the extrapolated bed's
    # default wall; a dynamic bed keeps the dummy wall, whose mirror sits at H + dz / 2)
    ref = RHO0 * (1.0 + 9.81 * (0.040 - z) / 16.0**2)
    np.testing.assert_allclose(rho_new[reach], ref[reach], rtol=1e-12)
    assert np.sqrt(np.mean(acc_x**2)) < 1e-9
    rho_dyn, acc_dyn, kind_dyn, z_dyn = out["dynamic"]
    assert np.all(rho_dyn[(kind_dyn == jaxsph.BED) & (z_dyn > -0.006)] == RHO0)
    assert np.sqrt(np.mean(acc_dyn**2)) > 1e-3  # the reset bed pushes the fluid: not vacuous


def test_corrected_velocity_gradient_is_exact_for_a_linear_field_inside_the_fluid():
    gamma = 5.0
    scene = jaxsph.channel(**STILL, scheme="consistent", jitter=0.3, max_neighbors=32,
                           velocity=lambda z: gamma * z)
    rates, _ = _rates_of(scene)
    z = np.asarray(scene.state.pos[:, 1])
    inner = _fluid(scene) & (z > 2 * scene.cfg.h) & (z < 0.042 - 2 * scene.cfg.h)
    g = np.asarray(rates.grad_u)[inner]
    np.testing.assert_allclose(g[:, 1], gamma, rtol=1e-9)  # du/dz
    np.testing.assert_allclose(g[:, [0, 2, 3]], 0.0, atol=1e-9)


def test_layer_stress_equals_the_plane_crossing_stress_for_pairwise_forces():
    """For the k17 scheme's antisymmetric pair forces the layer form of the budget is the
    Irving-Kirkwood one (the forces inside the layer cancel), on a disordered sheared flow."""
    from jaxsph import neighbors
    from jaxsph.physics.rates import plane_shear_stress

    scene = jaxsph.channel(**SMALL_CHANNEL, velocity=lambda z: 5.0 * z, jitter=0.2,
                           max_neighbors=32, scheme="k17")
    s, t, p, cfg = scene.state, scene.tags, scene.params, scene.cfg
    nbrs = jax.jit(neighbors.build, static_argnums=3)(s.pos, t.active, p.length, cfg)
    planes = np.array([0.011, 0.021, 0.031])
    # (each compiled: op by op these evaluations took several seconds each)
    a = jax.jit(plane_shear_stress, static_argnums=4)(s, t, nbrs, p, cfg, planes)
    b = jax.jit(layer_shear_stress, static_argnums=4)(s, t, nbrs, p, cfg, planes)
    for k in ("pressure", "sps", "laminar", "weight_above"):
        scale = np.max(np.abs(np.asarray(a[k]))) + 1e-30
        np.testing.assert_allclose(np.asarray(b[k]), np.asarray(a[k]), atol=1e-9 * scale)
    assert np.max(np.abs(np.asarray(a["pressure"]))) > 0  # a disordered arrangement: not vacuous
    terms = jax.jit(acceleration_terms, static_argnums=4)(s, t, nbrs, p, cfg)
    rates = jax.jit(compute_rates, static_argnums=4)(s, t, nbrs, p, cfg)
    total = sum(np.asarray(v) for v in terms.values()) + np.asarray(p.gravity)
    fl = _fluid(scene)
    np.testing.assert_allclose(total[fl], np.asarray(rates.acc)[fl], atol=1e-9)


def test_still_tank_stays_still_with_the_consistent_scheme():
    """From the lattice; the disordered start is the film's test below (a disordered still tank
    measured 8.9e-5 m/s and 0.013 rho g d_p after 0.5 s over the dynamic bed, but costs five
    more compilations as the shifting first outruns the neighbour skin)."""
    scene = jaxsph.channel(**STILL, scheme="consistent", integrator="leapfrog", cfl=1.0)
    res = jaxsph.simulate(scene, duration=0.3)
    assert res.flags & status.UNSTABLE == 0
    fl = _fluid(scene)
    v = np.abs(np.asarray(res.state.vel)[fl]).max()
    # measured 2.2e-5 m/s after 0.3 s (6.8e-6 over the dynamic bed); sqrt(g H) = 0.63 m/s
    assert v < 1e-4, v
    z = np.asarray(res.state.pos)[fl, 1]
    p = 16.0**2 * (np.asarray(res.state.rho)[fl] - RHO0)
    ref = RHO0 * 9.81 * (0.040 - z)  # zero at the mirror plane z_s = H (the no-slip wall's)
    # measured max deviation 0.008 rho g d_p: hydrostatic up to the surface row (the k17
    # scheme's surface row sits up to 0.76 rho g d_p off)
    assert np.abs(p - ref).max() < 0.05 * RHO0 * 9.81 * SMALL_CHANNEL["dp"]


def test_film_solution_of_the_sph_geometry():
    # the film of depth H + dz / 2 at the particle heights (issue 13: 0.1813 m/s)
    assert film_mean_velocity(depth=0.04, slope=0.003, nu=1e-4, dp=0.004) == pytest.approx(
        0.18129, rel=1e-4)
    # and it tends to the continuum film g S0 H^2 / (3 nu) as d_p -> 0
    u_an = 9.81 * 0.003 * 0.04**2 / (3e-4)
    means = [film_mean_velocity(depth=0.04, slope=0.003, nu=1e-4, dp=dp) / u_an
             for dp in (0.004, 0.002, 0.001, 0.00001)]
    assert means[-1] == pytest.approx(1.0, abs=1e-3)  # first order in d_p: 15 % above at 4 mm
    assert all(a > b for a, b in zip(means, means[1:], strict=False))
    z_s = 0.042
    # stress free at the mirror plane, zero on the bed row
    u = film_solution(np.array([0.0, z_s - 1e-6, z_s, z_s + 1e-6]), depth=0.04, slope=0.003,
                      nu=1e-4, dp=0.004)
    assert u[0] == 0 and u[1] == pytest.approx(u[2], rel=1e-9) and u[3] < u[2]
    # over the no-slip wall the SPH geometry is the film of depth H itself: its mean over the
    # rows at (k - 1/2) dz is the midpoint rule of the continuum film's, dz^2 / (8 H^2) above it
    u_rows = film_mean_velocity(depth=0.04, slope=0.003, nu=1e-4, dp=0.004, noslip=True)
    z = 0.004 * (np.arange(1, 11) - 0.5)
    assert u_rows == pytest.approx(np.mean(9.81 * 0.003 * (0.04 * z - z**2 / 2) / 1e-4),
                                   rel=1e-5)
    gx = 9.81 * np.sin(np.arctan(0.003))  # (u_an above takes sin(theta) = S0)
    assert u_rows / (gx * 0.04**2 / 3e-4) == pytest.approx(1.0 + 1.0 / (8 * 10**2), rel=1e-9)


def test_film_holds_its_analytic_velocity_from_a_disordered_start():
    """The laminar film of issue 13 (Re 60) from a 0.3 d_p-disordered start, 2 s: the
    consistent scheme holds the mean velocity of the analytic film and its profile (over its
    no-slip wall the film of depth H itself; measured U / U_film = 1.0035, MAE 0.5 % of U; over
    the dummy wall the film of depth H + dz / 2, 1.0056 of it, MAE 0.6 %), where the reference
    study's scheme (scheme="k17", same integrator) has lost two thirds of it (measured 0.34,
    MAE 62 %)."""
    # rebuild_every=1: the list is exact at every step either way (same U to 7 digits, measured);
    # the default 10 drops to 1 after a disordered start and grows back, compiling once per value
    # (27 s against 41 s here)
    scene = film(depth=0.04, slope=0.003, nu=1e-4, dp=0.004, jitter=0.3,
                 scheme="consistent", integrator="leapfrog", cfl=1.0, rebuild_every=1)
    res = jaxsph.simulate(scene, duration=2.0, blocks_per_chunk=20)
    assert res.flags & status.UNSTABLE == 0
    fl = _fluid(scene)
    u = np.asarray(res.state.vel)[fl, 0]
    z = np.asarray(res.state.pos)[fl, 1]
    assert scene.cfg.noslip
    ref = film_mean_velocity(depth=0.04, slope=0.003, nu=1e-4, dp=0.004, noslip=True)
    assert np.mean(u) / ref == pytest.approx(1.0, abs=0.02)
    exact = film_solution(z, depth=0.04, slope=0.003, nu=1e-4, dp=0.004, noslip=True)
    assert np.mean(np.abs(u - exact)) < 0.03 * ref


NEAR_BED = {  # the consistent scheme's near-bed discretisations (Config.wall, sps, drag_points)
    "default": {},  # no-slip wall, Laplacian SPS term, 2-point drag
    "dummy": dict(wall="dummy", sps="divergence", drag_points=1),  # before issue 26
    "noslip-divergence": dict(wall="noslip", sps="divergence"),
}


@pytest.mark.parametrize("scheme, near", [("k17", "dummy"), ("consistent", "default"),
                                          ("consistent", "dummy"),
                                          ("consistent", "noslip-divergence")])
def test_lattice_column_is_the_steady_state_of_its_2d_scheme_on_the_lattice(scheme, near):
    """The lattice column of each scheme and near-bed discretisation (ColumnConfig.scheme:
    mirror rows above the surface and the corrected gradient for "consistent"; its wall, SPS
    form and drag quadrature) is that 2D scheme's 1D reduction: its profile, laid on the
    channel's lattice, leaves every fluid particle of the same scheme balanced to 1 % of g S0
    (the rest: the 2D densities are hydrostatic, the column's rho_0), while the other scheme's
    column leaves it 10 % or more out of balance (measured)."""
    from jaxsph.columns import ColumnConfig, profile_for_scene
    from jaxsph.state import make_params

    prm = make_params(rd=0.012, slope=0.004, depth=0.04, length=0.16, mass=1.0)
    gs0 = 9.81 * 0.004
    opts = {} if scheme == "k17" else NEAR_BED[near]
    res = {}
    for col in ("k17", "consistent"):
        vel = profile_for_scene(prm, ColumnConfig(model="lattice", dp=0.004, scheme=col,
                                                  **({} if col == "k17" else opts)))
        scene = jaxsph.channel(**SMALL_CHANNEL, velocity=vel, scheme=scheme, **opts)
        rates, _ = _rates_of(scene)
        res[col] = np.abs(np.asarray(rates.acc)[_fluid(scene), 0]).max() / gs0
    other = "k17" if scheme == "consistent" else "consistent"
    # measured: 0.0082 (k17), 0.0010 (default), 0.0030 (dummy wall), 0.0027 (no-slip wall,
    # divergence); the other scheme's column 0.21 to 2.4
    assert res[scheme] < 0.01, res
    assert res[other] > 0.1, res


@pytest.mark.slow
@pytest.mark.parametrize("case", ["re60", "re300"])
def test_film_holds_its_analytic_velocity_for_100_s(case):
    """Issue 13's goal, as a validation run (about 2 to 10 minutes each on a 2-core CPU): the
    film over 95 to 100 s within 2 % of the analytic film of the SPH geometry (over the no-slip
    wall, the film of depth H itself), from a 0.3 d_p disordered start, profile MAE below 3 % of
    U (benchmarks/consistency.py measures the rest)."""
    slope, nu = {"re60": (0.003, 1e-4), "re300": (0.0006, 2e-5)}[case]
    scene = film(depth=0.04, slope=slope, nu=nu, dp=0.004, jitter=0.3, scheme="consistent",
                 integrator="leapfrog", cfl=1.0)
    ref = film_mean_velocity(depth=0.04, slope=slope, nu=nu, dp=0.004, noslip=True)
    fl = _fluid(scene)
    late = []

    def on_chunk(info):
        if info["time"] >= 95.0:
            s = info["carry"].state
            u, z = np.asarray(s.vel)[fl, 0], np.asarray(s.pos)[fl, 1]
            exact = film_solution(z, depth=0.04, slope=slope, nu=nu, dp=0.004, noslip=True)
            late.append((np.mean(u), np.mean(np.abs(u - exact))))

    res = jaxsph.simulate(scene, duration=100.0, blocks_per_chunk=60, callback=on_chunk)
    assert res.flags & status.UNSTABLE == 0 and late
    u_mean, mae = np.mean(np.asarray(late), 0)
    assert u_mean / ref == pytest.approx(1.0, abs=0.02)
    assert mae < 0.03 * ref


def test_a_crest_datum_channel_and_its_column_share_one_model_depth():
    """The default suite's guard of the like-for-like comparison the slow test below makes: a
    crest-datum channel is H + R_d deep, its column start is the lattice column of that depth,
    and the particles' mean velocity is that column's depth mean. A column only H deep, the
    reading of a stale test, is another flow: measured 0.175 against 0.226 m/s (6 s)."""
    from jaxsph import columns
    from jaxsph.runner import ChannelSpec, build_scenes
    from jaxsph.state import make_params

    spec = ChannelSpec.from_case("S004H40", rd=0.012)
    scene = build_scenes([spec], dp=0.004, sphere_diameter=0.024, init="column",
                         turbulence="mixing-length", cfg_kw={"scheme": "consistent"},
                         dtype=None, columns=10)[0]
    assert float(scene.params.depth) == pytest.approx(spec.model_depth) == pytest.approx(0.052)
    fl = _fluid(scene)
    u_2d = float(np.mean(np.asarray(scene.state.vel)[fl, 0]))

    def column_mean(depth):
        prm = make_params(rd=spec.rd, slope=spec.slope, depth=depth, length=0.04, mass=1.0,
                          sphere_diameter=0.024)
        cfg = columns.ColumnConfig(model="lattice", dp=0.004, scheme="consistent")
        return float(columns.depth_mean_velocity(columns.steady_profile(prm, cfg)))

    assert u_2d == pytest.approx(column_mean(spec.model_depth), rel=1e-6)
    assert column_mean(spec.depth) < 0.95 * u_2d  # the H-deep column: another flow


@pytest.mark.slow
def test_turbulent_channel_holds_its_column_and_the_bed_carries_no_pressure_friction():
    """Guards the consistent scheme's turbulent channel against its continuum column (35 s on
    the 2-core CPU). S004H40 at 4 mm in the default crest datum, from the lattice column, 30 s:
    over the extrapolated bed U over the last 5 s stays within 3 % of the continuum column of
    the same model depth D = H + R_d (both means over all of D), and the pressure carries less
    than 2 % of the weight of the water at every depth, the bed included. Measured: U / U_column
    = 1.0053, pressure below 1e-4. Over the dynamic bed the same run fell 7 % after 11 s, when
    the bed's pressure came to carry 0.2 to 0.3 of the weight."""
    from jaxsph import columns
    from jaxsph.cases import calibrated_rd
    from jaxsph.runner import ChannelSpec, initial_velocity
    from jaxsph.state import make_params

    spec = ChannelSpec.from_case("S004H40", rd=calibrated_rd("S004H40"))
    vel = initial_velocity(spec, "column", dp=0.004, sphere_diameter=0.024,
                           turbulence="mixing-length")
    scene = jaxsph.channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=0.004,
                           length=2 * spec.depth, velocity=vel, integrator="leapfrog", cfl=1.0)
    # like with like: the column as deep as the scene (the model depth D = H + R_d of the crest
    # datum), and both means over that whole depth
    assert scene.params.depth == pytest.approx(spec.model_depth)
    prm = make_params(rd=spec.rd, slope=spec.slope, depth=spec.model_depth,
                      length=4 * spec.depth, mass=1.0, sphere_diameter=0.024)
    u_col = float(columns.depth_mean_velocity(columns.steady_profile(
        prm, columns.ColumnConfig(model="continuum", dp=0.004))))
    fl = _fluid(scene)
    planes = np.array([0.002, 0.006, 0.02])  # below the first fluid row, above it, mid-depth
    late = []

    def on_chunk(info):
        if info["time"] >= 25.0:
            c = info["carry"]
            b = layer_shear_stress(c.state, c.tags, _build(c.state.pos, c.tags, scene.params,
                                                           info["cfg"]),
                                   scene.params, info["cfg"], planes)
            late.append([float(np.mean(np.asarray(c.state.vel)[fl, 0]))]
                        + list(np.asarray(b["pressure"]) / np.asarray(b["weight_above"])))

    res = jaxsph.simulate(scene, duration=30.0, blocks_per_chunk=15, callback=on_chunk)
    assert res.flags & status.UNSTABLE == 0 and late
    late = np.mean(np.asarray(late), 0)
    assert late[0] / u_col == pytest.approx(1.0, abs=0.03), late[0] / u_col
    assert np.all(np.abs(late[1:]) < 0.02), late[1:]


@pytest.mark.parametrize("scheme", ["consistent", pytest.param("k17", marks=pytest.mark.slow)])
def test_rates_in_tiles_equal_the_rates_in_one_tile(small_channel, scheme):
    """Guards tiled rate passes against one tile (the k17 variant is slow, about 10 s: its tiling
    is the consistent variant's)."""
    # Config.tile splits each pass over tiles of targets (physics.rates.Tiles); 520 particles in
    # tiles of at most 96 (six tiles of 88, the last one padded) must give the same rates and
    # budget terms to round-off
    from jaxsph.physics.rates import tile_size

    sc = jaxsph.channel(**SMALL_CHANNEL, scheme=scheme, velocity=lambda z: 2.0 * z, jitter=0.2)
    one, tiled = sc.cfg.replace(tile=0), sc.cfg.replace(tile=96)
    assert tile_size(tiled, sc.cfg.capacity) == 88
    nbrs = _build(sc.state.pos, sc.tags, sc.params, one)
    assert not int(nbrs.flags)
    r1, r2 = (_rates(sc.state, sc.tags, nbrs, sc.params, c) for c in (one, tiled))
    for a, b in zip(r1, r2, strict=True):
        if a is not None:
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-9)
    t1, t2 = (jax.jit(acceleration_terms, static_argnums=4)(sc.state, sc.tags, nbrs, sc.params, c)
              for c in (one, tiled))
    for k in t1:
        np.testing.assert_allclose(t2[k], t1[k], rtol=1e-12, atol=1e-9)


def test_bed_density_on_the_bed_slots_alone_equals_it_on_every_slot(small_channel):
    # Config.bed_slots: with the bed in the first slots (the chunk's cell order puts it there),
    # the extrapolated bed density is evaluated there only; with the bed elsewhere, everywhere
    sc = jaxsph.channel(**SMALL_CHANNEL, velocity=lambda z: 2.0 * z, jitter=0.2)
    bed = np.asarray(sc.tags.kind) == jaxsph.BED
    assert sc.cfg.bed_slots == bed.sum() == 120 and sc.cfg.bed_extrapolated
    rates = jax.jit(compute_rates, static_argnums=(4, 5))
    for order in (np.concatenate([np.flatnonzero(bed), np.flatnonzero(~bed)]),  # bed first
                  np.arange(len(bed))):  # the scene's own order: fluid first
        s, t = jax.tree.map(lambda a, o=order: a[o], (sc.state, sc.tags))
        nbrs = _build(s.pos, t, sc.params, sc.cfg)
        full = rates(s, t, nbrs, sc.params, sc.cfg, 0)
        head = rates(s, t, nbrs, sc.params, sc.cfg, sc.cfg.bed_slots)
        for a, b in zip(full, head, strict=True):
            if a is not None:
                np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-9)
