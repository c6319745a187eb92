"""Compilation behaviour: vmapped batches equal single runs, and parameters never recompile."""

import jax
import numpy as np
import pytest

import jaxsph
from jaxsph.batch import stack, sweep
from jaxsph.integrate import init_carry
from jaxsph.simulate import compiled_chunk

SMALL = dict(depth=0.04, slope=0.004, rd=0.012, dp=0.004, datum="bed")
DURATION = 0.004  # about 55 steps


def _start(z):
    return 0.3 * np.ones_like(z)


@pytest.mark.slow  # (22 to 35 s; the default run must stay under 10 minutes)
def test_sweep_over_eight_rd_values_equals_eight_single_runs():
    """Guards a vmapped R_d sweep against single runs of the same channel (about 30 s)."""
    scene = jaxsph.channel(**SMALL, velocity=_start)
    rds = np.linspace(0.004, 0.024, 8)
    batched = jaxsph.simulate(sweep(scene, rd=rds), duration=DURATION)
    assert np.all(batched.flags == 0)
    for i in (0, 3, 7):  # three members suffice to show it; they share one compilation
        single = jaxsph.simulate(
            jaxsph.channel(**{**SMALL, "rd": float(rds[i])}, velocity=_start), duration=DURATION
        )
        np.testing.assert_allclose(batched.state.vel[i], single.state.vel, rtol=0, atol=1e-12)
        assert batched.time[i] == single.time
    # the members really differ: R_d changes the drag
    assert np.abs(np.asarray(batched.state.vel[0] - batched.state.vel[7])).max() > 1e-4


@pytest.mark.slow  # (22 to 35 s; the default run must stay under 10 minutes)
def test_scenes_of_different_sizes_padded_to_one_batch_equal_their_single_runs():
    """Guards the padding of scenes of different sizes into one batch (about 30 s)."""
    small = jaxsph.channel(**SMALL, velocity=_start)
    deep = jaxsph.channel(**{**SMALL, "depth": 0.048}, velocity=_start)
    assert deep.n_particles > small.n_particles
    batch = stack([small, deep])
    assert batch.cfg.capacity == deep.n_particles
    res = jaxsph.simulate(batch, duration=DURATION)
    for i, scene in enumerate((small, deep)):
        single = jaxsph.simulate(scene, duration=DURATION)
        n = scene.n_particles
        np.testing.assert_allclose(res.state.vel[i][:n], single.state.vel, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.state.rho[i][:n], single.state.rho, rtol=1e-13)
        assert not np.any(np.asarray(batch.tags.active[i][n:]))


def test_changing_rd_slope_or_depth_does_not_recompile():
    # two depths padded to one capacity and one grid share a configuration
    kw = dict(capacity=700, length_max=0.2, depth_max=0.05)
    a = jaxsph.channel(**SMALL, **kw)
    b = jaxsph.channel(**{**SMALL, "depth": 0.044, "rd": 0.006, "slope": 0.003}, **kw)
    assert a.cfg == b.cfg
    fn = compiled_chunk(a.cfg, 1, None, False)
    before = fn.program._cache_size()
    for scene in (a, b):
        for params in (scene.params, scene.params._replace(rd=scene.params.rd * 0.5),
                       scene.params._replace(slope=scene.params.slope * 2)):
            out = fn(init_carry(scene.state, scene.tags, params, 1e-3), params)
            jax.block_until_ready(out)
    assert fn.program._cache_size() - before <= 1  # at most the first call compiles
    assert fn.program._cache_size() == 1


def test_changing_the_rebuild_interval_does_not_recompile_and_changes_only_the_lists():
    # the host changes rebuild_every between chunks (a skin exceeded, a calmer flow): one
    # program serves every interval, and the interval is really used
    from jaxsph import status

    scene = jaxsph.channel(**SMALL, velocity=lambda z: 1.0 * z / 0.04)  # a strong shear
    runs = {}
    for every in (30, 5, 1):
        fn = compiled_chunk(scene.cfg.replace(rebuild_every=every), 1, None, False)
        carry = init_carry(scene.state, scene.tags, scene.params, 1.0)
        runs[every] = jax.block_until_ready(fn(carry, scene.params))
        assert fn.program._cache_size() == 1
    assert compiled_chunk(scene.cfg, 1, None, False).program is fn.program
    # one list for 30 steps misses pairs in this shear (about 2 mm of spread against the
    # 0.6 mm half-skin); a list every 5 steps or every step does not, and the two runs differ
    # only in when their lists were built: the same pairs within 2h
    assert runs[30].flags & status.SKIN_EXCEEDED
    for every in (5, 1):
        assert runs[every].flags == 0 and runs[every].steps == 30
    np.testing.assert_allclose(runs[5].state.vel, runs[1].state.vel, rtol=0, atol=1e-6)
