"""Inflow/outflow buffer boundaries (spec section 5): the hook on hand-made states, and one short
open-channel run from the log law that checks the flux balance, the particle count and the
uniformity (float64 for the unit tests, see conftest; float32 for the run, to keep it short)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph import diagnostics as dg
from jaxsph import status
from jaxsph.boundaries import FluxObserver, InflowOutflow, flux_balance, open_channel
from jaxsph.state import BED, FLUID, INFLOW, OUTFLOW, State, Tags, make_params

SMALL = dict(depth=0.04, slope=0.004, rd=0.012, dp=0.004, datum="bed")
DP, L = 0.004, 0.04
HOOK = InflowOutflow(dx=DP, h=1.2 * DP, probe_offset=0.5 * DP, n_inflow=4, n_candidates=64)
PROBE = jax.jit(HOOK.probe)
PARAMS = make_params(rd=0.012, slope=0.004, depth=0.04, length=L, mass=1000 * DP * DP)


TINY = 32  # slots of every hand-made state, so that each hook variant compiles once


@functools.cache
def _apply(hook):
    return jax.jit(hook.apply)


def _tiny(parts, n_free):
    """A hand-made state: parts is a list of (kind, x, z, u, w, rho), then n_free empty slots,
    then (up to TINY) slots that are active BED particles far away (x = 1 m), so that they are
    neither free nor near anything."""
    rows = list(parts) + [(OUTFLOW, -1.0, -1.0, 0.0, 0.0, 1000.0)] * n_free
    n_act = len(parts)
    rows += [(BED, 1.0, -1.0, 0.0, 0.0, 1000.0)] * (TINY - len(rows))
    a = np.asarray([r[1:] for r in rows], float)
    state = State(jnp.asarray(a[:, 0:2]), jnp.asarray(a[:, 2:4]), jnp.asarray(a[:, 4]))
    kind = jnp.asarray([r[0] for r in rows], jnp.int32)
    idx = jnp.arange(len(rows))
    active = (idx < n_act) | (idx >= n_act + n_free)
    return state, Tags(kind, active)


def _fluid_block(u=0.3, w=0.0, rho=1001.0):
    """Fluid on the lattice 0 < x < 4 d_p, 0 < z < 5 d_p, uniform velocity and density."""
    return [(FLUID, (i + 0.5) * DP, (k + 1) * DP, u, w, rho) for i in range(4) for k in range(5)]


def test_an_inflow_particle_that_crosses_the_inlet_becomes_fluid_and_respawns_at_the_threshold():
    z = 2 * DP
    inflow = [(INFLOW, -0.1e-3, z, 0.0, 0.0, 1000.0),  # crosses: 0.3 m/s * 1 ms = 0.3 mm
              (INFLOW, -1.1e-3, z + DP, 0.0, 0.0, 1000.0),  # does not
              (INFLOW, -0.2e-3, z + 2 * DP, 0.0, 0.0, 1000.0)]  # crosses too
    fluid = _fluid_block()
    state, tags = _tiny(fluid + inflow, n_free=3)
    n0 = len(fluid)
    new, tg, flags, moved = _apply(HOOK)(state, tags, PARAMS, 1e-3)
    kind, active = np.asarray(tg.kind), np.asarray(tg.active)
    pos, vel, rho = (np.asarray(a) for a in new)
    assert int(flags) == 0
    # both crossing particles are fluid now, where they crossed to (x = -0.1 mm + 0.3 mm, to
    # round-off), and carry the probed (uniform) velocity and density exactly
    assert kind[n0] == FLUID and kind[n0 + 2] == FLUID and kind[n0 + 1] == INFLOW
    np.testing.assert_allclose(pos[[n0, n0 + 2], 0], [0.2e-3, 0.1e-3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(vel[n0:n0 + 3], [[0.3, 0.0]] * 3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rho[n0:n0 + 3], 1001.0, rtol=1e-15)
    # two new inflow particles in the first two free slots, by rank, at x - 3 dx, same elevation
    spawned = np.flatnonzero(moved)
    assert list(spawned) == [n0 + 3, n0 + 4]
    assert np.all(kind[spawned] == INFLOW) and np.all(active[spawned]) and not active[n0 + 5]
    np.testing.assert_allclose(pos[spawned], [[0.2e-3 - 3 * DP, z], [0.1e-3 - 3 * DP, z + 2 * DP]],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(vel[spawned], [[0.3, 0.0]] * 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rho[spawned], 1001.0, rtol=1e-15)
    # the fluid itself is not touched by the hook
    np.testing.assert_array_equal(pos[:n0], np.asarray(state.pos)[:n0])


def test_a_spawn_without_a_free_slot_is_flagged():
    fluid = _fluid_block()
    crossing = [(INFLOW, -0.1e-3, (k + 1) * DP, 0.0, 0.0, 1000.0) for k in range(2)]
    state, tags = _tiny(fluid + crossing, n_free=1)  # two crossings, one free slot
    _, tg, flags, moved = _apply(HOOK)(state, tags, PARAMS, 1e-3)
    assert int(flags) == status.BUFFER_EXHAUSTED
    assert int(np.sum(moved)) == 1  # the slot there was is still used


def test_an_outflow_particle_past_the_threshold_is_deactivated():
    thr = L + 3 * DP
    # the step has just moved this fluid particle past the outlet line (the hook moves no fluid)
    parts = [(FLUID, L + 0.1e-3, 0.02, 0.3, 0.01, 1002.0),
             (OUTFLOW, L + 2 * DP, 0.01, 0.25, -0.02, 1003.0),  # moves, stays
             (OUTFLOW, thr - 0.1e-3, 0.03, 0.2, 0.0, 1004.0),  # crosses the threshold
             (BED, L + DP, 0.0, 0.0, 0.0, 1005.0)]
    state, tags = _tiny(parts, n_free=2)
    new, tg, flags, moved = _apply(HOOK)(state, tags, PARAMS, 1e-3)
    kind, active = np.asarray(tg.kind), np.asarray(tg.active)
    pos, vel, rho = (np.asarray(a) for a in new)
    assert int(flags) == 0 and not np.any(moved)
    assert kind[0] == OUTFLOW and active[0]
    assert pos[0, 0] == L + 0.1e-3  # converted where it is; it moves from the next step on
    # the one that was already outflow moves with its frozen velocity, which it keeps
    np.testing.assert_allclose(pos[1], [L + 2 * DP + 0.25e-3, 0.01 - 0.02e-3], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(vel[:3], np.asarray(state.vel)[:3])
    np.testing.assert_array_equal(rho[:3], np.asarray(state.rho)[:3])
    assert kind[1] == OUTFLOW and active[1]
    assert not active[2]  # past L + 3 dx: its slot is free again
    assert kind[3] == BED and active[3] and pos[3, 0] == L + DP


def test_the_shepard_probe_is_biased_at_the_bed_and_the_linear_fit_is_not():
    """Shepard averaging is exact for a uniform field but reads a linear profile high at the
    lowest row, where the support is one-sided; the first-order fit is exact there."""
    zs = jnp.asarray([DP, 3 * DP])
    uniform, _ = _tiny(_fluid_block(u=0.3), n_free=0)
    sheared = [(FLUID, x, z, 10.0 * z, 0.0, 1000.0) for (_, x, z, *_r) in _fluid_block()]
    sheared, tags = _tiny(sheared, n_free=0)
    u, rho, cover, overflow = PROBE(uniform, tags, PARAMS, zs)
    np.testing.assert_allclose(u[:, 0], 0.3, rtol=1e-14)
    np.testing.assert_allclose(rho, 1001.0, rtol=1e-14)
    assert not overflow and np.all(cover > 0.4)
    u_s, *_ = PROBE(sheared, tags, PARAMS, zs)
    linear = dataclasses.replace(HOOK, interpolation="linear")
    u_l, *_ = jax.jit(linear.probe)(sheared, tags, PARAMS, zs)
    exact = 10.0 * np.asarray(zs)
    # measured: Shepard +19 % at the lowest row, 0 at the middle row (symmetric support there)
    assert float(u_s[0, 0] / exact[0] - 1) > 0.1
    np.testing.assert_allclose(u_s[1, 0], exact[1], rtol=1e-12)
    np.testing.assert_allclose(u_l[:, 0], exact, rtol=1e-10)


def test_the_hook_under_vmap_equals_two_separate_calls():
    def scene(u):
        parts = _fluid_block(u=u) + [
            (INFLOW, -0.1e-3, 2 * DP, 0.0, 0.0, 1000.0),  # crosses in both members
            (INFLOW, -0.25e-3, 3 * DP, 0.0, 0.0, 1000.0),  # in a (0.3 mm) but not b (0.225 mm)
            (FLUID, L + 0.1e-3, 2 * DP, u, 0.0, 1001.0),  # has crossed the outlet line
            (OUTFLOW, L + 3 * DP - 0.25e-3, DP, u, 0.01, 1002.0)]  # leaves in a, not in b
        return _tiny(parts, n_free=3)

    (sa, ta), (sb, tb) = scene(0.3), scene(0.15)
    dts = jnp.asarray([1e-3, 1.5e-3])
    stack = lambda *t: jax.tree.map(lambda *x: jnp.stack(x), *t)  # noqa: E731
    batched = jax.jit(jax.vmap(HOOK.apply))(stack(sa, sb), stack(ta, tb),
                                           stack(PARAMS, PARAMS), dts)
    singles = [_apply(HOOK)(sa, ta, PARAMS, dts[0]), _apply(HOOK)(sb, tb, PARAMS, dts[1])]
    for i, single in enumerate(singles):
        for x, y in zip(jax.tree.leaves(single), jax.tree.leaves(batched), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y)[i], rtol=1e-14, atol=1e-16)
    # the two members did different things: 2 spawns and a removal, against 1 and none
    assert [int(np.sum(s[3])) for s in singles] == [2, 1]
    assert [int(np.sum(s[1].active)) for s in singles] == [TINY - 3 + 2 - 1, TINY - 3 + 1]
    assert all(int(s[1].kind[22]) == OUTFLOW for s in singles)


def test_a_probe_outlet_copies_the_fluid_just_inside():
    parts = [(FLUID, L - (i + 0.5) * DP, (k + 1) * DP, 0.2, 0.0, 1002.0)
             for i in range(4) for k in range(5)]
    parts += [(OUTFLOW, L + DP, 3 * DP, 0.5, 0.1, 1009.0)]
    state, tags = _tiny(parts, n_free=1)
    hook = dataclasses.replace(HOOK, outlet="probe", n_outflow=2)
    new, tg, flags, _ = _apply(hook)(state, tags, PARAMS, 1e-3)
    assert int(flags) == 0
    np.testing.assert_allclose(np.asarray(new.vel)[20], [0.2, 0.0], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(float(new.rho[20]), 1002.0, rtol=1e-14)
    # and it moves along x with the copied velocity (its elevation is kept)
    np.testing.assert_allclose(np.asarray(new.pos)[20], [L + DP + 0.2e-3, 3 * DP], rtol=0,
                               atol=1e-15)


# ---- open-channel runs from the log law (float32, c0 = 10 m/s to take fewer steps) -----------


@functools.cache
def _column_start():
    from jaxsph.runner import ChannelSpec, initial_velocity

    spec = ChannelSpec(depth=SMALL["depth"], slope=SMALL["slope"], rd=SMALL["rd"])
    return initial_velocity(spec, "column", dp=SMALL["dp"], sphere_diameter=0.024,
                            turbulence="mixing-length")


def _log_law_start():
    h, s0 = SMALL["depth"], SMALL["slope"]
    u_star = np.sqrt(9.81 * h * s0)
    ks = dg.log_law_reconstruction(depth=h, u_star=u_star, bulk_velocity=0.2712)
    return lambda z: np.maximum(dg.log_law(z, u_star, ks), 0.0)


def _scene(start="column", **kw):
    """The shared 4 mm channel with open ends (L = 4 H), from the lattice column's profile or
    the log law of test 1's bulk velocity; kw: open_channel options (default: the consistent
    scheme and its buffers, leapfrog at C = 1)."""
    kw = {"integrator": "leapfrog", "cfl": 1.0, **kw}
    vel = _column_start() if start == "column" else _log_law_start()
    return open_channel(**SMALL, velocity=vel, dtype=jnp.float32, sound_speed=10.0, **kw)


def _run(duration, window, **kw):
    """A run of `_scene(**kw)`. The observers: whole-run flux counts, and (nested) windowed flux
    counts and profiles over the last `window` seconds."""
    scene = _scene(**kw)
    obs = FluxObserver(inner=FluxObserver(inner=dg.ProfileObserver(n_bins=10, window=window),
                                          window=window))
    res = jaxsph.simulate(scene, duration=duration, observer=obs, blocks_per_chunk=16)
    return scene, res


@pytest.fixture(scope="module")
def run():
    return _run(DURATION, WINDOW)


DURATION = 1.0  # s of flow, about 2100 leapfrog steps (most of this test's time is compiling)
WINDOW = 0.75  # s


def test_the_open_channel_mirrors_its_buffers_and_its_bed_follows_them():
    """Scheme "consistent" with open ends: the surface ghosts include the inflow and outflow
    particles near the surface (so the fluid next to either end has a complete support), and
    the extrapolated bed under a buffer takes its density from the buffer particles above it
    (the fluid is out of its reach there)."""
    from jaxsph import ghosts
    from jaxsph.physics.rates import drift_rates

    scene = _scene(start="log-law")
    cfg, params = scene.cfg, scene.params
    assert cfg.ghost_capacity > 0 and cfg.bed_extrapolated and not scene.boundary.bed_ends
    # (compiled: the list built op by op takes 15 s, compiled 2)
    nbrs = jax.jit(ghosts.build, static_argnums=3)(scene.state.pos, scene.tags, params, cfg)
    src = np.asarray(nbrs.ghost_src)[np.asarray(nbrs.ghost_active)]
    kind, pos = np.asarray(scene.tags.kind), np.asarray(scene.state.pos)
    top = pos[:, 1] > float(ghosts.surface_elevation(params.depth, cfg.dp)) - cfg.cutoff
    for k in (FLUID, INFLOW, OUTFLOW):  # every such particle near the surface, and no other
        assert set(np.flatnonzero(top & (kind == k))) <= set(src.tolist()), k
    assert set(kind[src].tolist()) == {FLUID, INFLOW, OUTFLOW}
    # raise the buffers' density by 1 kg/m^3: the bed under them, beyond the fluid's reach,
    # follows; the bed under the middle of the channel does not
    buffer = jnp.asarray(np.isin(kind, (INFLOW, OUTFLOW)))
    raised = scene.state._replace(rho=jnp.where(buffer, scene.state.rho + 1.0, scene.state.rho))
    length = float(params.length)
    x = pos[:, 0]
    reached = (kind == BED) & (pos[:, 1] > DP - 2 * cfg.h)  # the bed rows with water in reach
    far = reached & (((x < -2 * cfg.h) & (x > -3 * DP))
                     | ((x > length + 2 * cfg.h) & (x < length + 3 * DP)))
    mid = reached & (np.abs(x - 0.5 * length) < DP)
    assert far.sum() >= 4 and mid.sum() >= 2
    # the density after a zero time step: the extrapolated bed's, everyone else's unchanged
    bed_rho = jax.jit(lambda st: drift_rates(st, scene.tags, nbrs, params, cfg, 0.0)[0])
    change = np.asarray(bed_rho(raised)) - np.asarray(bed_rho(scene.state))
    np.testing.assert_allclose(change[far], 1.0, rtol=0, atol=1e-3)
    np.testing.assert_allclose(change[mid], 0.0, rtol=0, atol=1e-4)


def test_inflow_and_outflow_counts_add_up_and_balance(run):
    """The bookkeeping is exact, and the fluxes balance to within what the start-up changes in
    the fluid count: measured +0.21 % over the 1 s from the lattice column (475 in, 474 out; one
    particle is 0.21 %, and the fluid count moved between 400 and 406 as the column's profile
    settled) and +0.28 % over the last 0.75 s. The paper's 0.5 % belongs to a settled flow: the
    slow test below, over 20 s."""
    scene, res = run
    whole, window = flux_balance(res), flux_balance(res.accum["inner"])
    assert int(whole["n_in"]) > 400
    n_fluid_end = int(np.sum(np.asarray(res.tags.active) & (np.asarray(res.tags.kind) == FLUID)))
    assert int(whole["n_in"]) - int(whole["n_out"]) == n_fluid_end - scene.n_fluid
    assert abs(float(whole["imbalance"])) < 0.01, whole
    assert abs(float(window["imbalance"])) < 0.01, window


def test_particle_count_stays_bounded_and_slots_never_run_out(run):
    scene, res = run
    assert int(res.flags) == 0, status.describe(int(res.flags))  # BUFFER_EXHAUSTED included
    lo, hi = (int(v) for v in flux_balance(res)["n_active"])
    n0 = scene.n_particles
    # within 3 % of the start (measured 615 to 622 of 616)
    assert 0.97 * n0 <= lo <= hi <= 1.03 * n0, (lo, hi, n0)
    assert hi - n0 < scene.spare


def test_flow_is_roughly_uniform_along_the_channel_after_a_short_run(run):
    scene, res = run
    prof = dg.profiles(res.accum["inner"]["inner"], scene.params)
    # measured 0.50 % (0.19126, 0.19069, 0.19031 m/s over the last 0.75 s of the start-up); the
    # paper's 0.5 % over a settled flow is the slow test's
    assert dg.uniformity(prof["station_u"]) < 0.01, prof["station_u"]


@pytest.fixture(scope="module")
def long_run():
    # the reference study's scheme and method (k17, inlet probe, predictor-corrector C = 0.25)
    return _run(4.0, 3.0, start="log-law", scheme="k17", integrator="predictor-corrector",
                cfl=0.25)


@pytest.mark.slow
def test_volume_flux_balances_to_half_a_percent_over_four_seconds(long_run):
    """Guards the k17 open channel's flux bookkeeping over a 4 s run (the module's long run, about
    2 minutes, shared with the uniformity check)."""
    scene, res = long_run
    assert int(res.flags) == 0, status.describe(int(res.flags))
    whole, window = flux_balance(res), flux_balance(res.accum["inner"])
    # the paper's check; measured -0.03 % over the run (2739 in, 2740 out), +0.15 % over the last
    # 3 s
    assert abs(float(whole["imbalance"])) < 0.005, whole
    assert abs(float(window["imbalance"])) < 0.005, window
    lo, hi = (int(v) for v in whole["n_active"])
    assert 0.97 * scene.n_particles <= lo <= hi <= 1.03 * scene.n_particles


@pytest.mark.slow
def test_flow_is_uniform_to_half_a_percent_over_four_seconds(long_run):
    """Guards the k17 open channel's uniformity over the shared 4 s run: the three stations' mean
    velocities over the last 3 s differ by less than the paper's 0.5 % (measured 0.36 % on
    fc0b0e2: stations 0.2527, 0.2533, 0.2536 m/s; it was an expected failure at 0.60 % when the
    test was written, and has passed since)."""
    scene, res = long_run
    prof = dg.profiles(res.accum["inner"]["inner"], scene.params)
    assert dg.uniformity(prof["station_u"]) < 0.005, prof["station_u"]


@pytest.mark.slow  # (about 6 min)
def test_the_default_open_channel_is_uniform_to_half_a_percent_over_twenty_seconds():
    """Guards the default (consistent) open channel's uniformity over 20 s (about 6 minutes). The
    paper's uniformity check on the default open channel (consistent scheme, row probes, the
    ends coupled by outlet="cross", leapfrog C = 1): the three stations' mean velocities over
    the last 10 s of 20 s from the lattice column differ by less than 0.5 %, and the fluxes in
    and out by less than 0.5 %. (It checks uniformity along the channel, not the level of U:
    benchmarks/open_channel.py compares that with the periodic channel.)"""
    scene, res = _run(20.0, 10.0)
    assert int(res.flags) == 0, status.describe(int(res.flags))
    prof = dg.profiles(res.accum["inner"]["inner"], scene.params)
    assert dg.uniformity(prof["station_u"]) < 0.005, prof["station_u"]
    assert abs(float(flux_balance(res)["imbalance"])) < 0.005
    assert abs(float(flux_balance(res.accum["inner"])["imbalance"])) < 0.005


@pytest.mark.slow  # (22 to 35 s; the default run must stay under 10 minutes)
def test_exhausted_buffer_slots_are_grown_and_the_chunk_rerun_without_losing_the_run():
    """Guards the host's regrowth of exhausted buffer slots (about 30 s). No free slot at the
    start: the first spawn overflows, the host appends inactive slots (simulate.pad_slots) and
    reruns the chunk, so the run equals one that had the room from the start (both use the grown
    capacity, hence one compiled program; measured bit-identical)."""
    from jaxsph.simulate import pad_slots

    h, s0 = SMALL["depth"], SMALL["slope"]
    u_star = np.sqrt(9.81 * h * s0)
    ks = dg.log_law_reconstruction(depth=h, u_star=u_star, bulk_velocity=0.2712)
    scene = open_channel(**SMALL, velocity=lambda z: np.maximum(dg.log_law(z, u_star, ks), 0.0),
                         dtype=jnp.float32, sound_speed=10.0)
    n = scene.n_particles
    full = dataclasses.replace(scene, state=jax.tree.map(lambda a: a[:n], scene.state),
                               tags=jax.tree.map(lambda a: a[:n], scene.tags),
                               cfg=scene.cfg.replace(capacity=n))
    res = jaxsph.simulate(full, duration=0.03, observer=FluxObserver(), blocks_per_chunk=4)
    assert res.regrowths >= 1 and res.cfg.capacity > n
    assert int(res.flags) == 0, status.describe(int(res.flags))
    balance = flux_balance(res)
    assert int(balance["n_in"]) > 0  # spawns happened, in the slots that were added
    n_fluid = int(np.sum(np.asarray(res.tags.active) & (np.asarray(res.tags.kind) == FLUID)))
    assert int(balance["n_in"]) - int(balance["n_out"]) == n_fluid - scene.n_fluid
    # the same run with the room from the start
    carry = jaxsph.init_carry(full.state, full.tags, full.params, 0.03, observer=FluxObserver())
    padded = pad_slots(carry, n, res.cfg.capacity, batched=False)
    roomy = dataclasses.replace(full, state=padded.state, tags=padded.tags, cfg=res.cfg)
    ref = jaxsph.simulate(roomy, duration=0.03, observer=FluxObserver(), blocks_per_chunk=4)
    assert ref.regrowths == 0
    np.testing.assert_array_equal(np.asarray(res.state.vel), np.asarray(ref.state.vel))
    np.testing.assert_array_equal(np.asarray(res.tags.active), np.asarray(ref.tags.active))


def test_a_frictionless_plug_keeps_its_speed_through_the_open_ends():
    """No shear, no drag, no slope: the open channel's only forces are its ends'. A uniform plug
    at 0.3 m/s must keep its speed. Measured with the default buffers (row probes, the ends
    coupled by outlet="cross") over 1 s: U between 0.3000 and 0.3010 m/s; with a probed outlet
    and the inflow read at the inlet, 0.2993 to 0.3003. With the spec's Shepard probes a plug of
    H = 50 mm gained 8.5 % in 1 s (near the bed and the surface the one-sided average biases the
    inflow density of the hydrostatic column, so the inflow pushes); with the inflow read at the
    outlet and a frozen outlet it lost 11 % (docs/results.md)."""
    scene = open_channel(depth=SMALL["depth"], slope=1e-6, rd=SMALL["rd"], dp=DP,
                         velocity=lambda z: np.full_like(z, 0.3), turbulence="none", drag=False,
                         nu=1e-7, integrator="leapfrog", cfl=1.0, dtype=jnp.float32)
    seen = []

    def mean_u(info):
        c = info["carry"]
        fluid = np.asarray(c.tags.active) & (np.asarray(c.tags.kind) == FLUID)
        seen.append(float(np.mean(np.asarray(c.state.vel)[fluid, 0])))

    res = jaxsph.simulate(scene, duration=1.0, callback=mean_u, blocks_per_chunk=4)
    assert int(res.flags) == 0, status.describe(int(res.flags))
    assert len(seen) > 20
    np.testing.assert_allclose(seen, 0.3, rtol=0.01)
