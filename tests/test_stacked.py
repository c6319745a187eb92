"""A batch's members stacked into one particle system (`jaxsph.stacked`, JAXSPH_BATCH=stacked,
an option) give what the members mapped one by one give: states, clocks, flags and observers,
tangents, and a run resumed from a mapped run's carry. The two runs are slow (37 and 90 s,
compiling): the option is not the default, and the default run keeps its 10 minutes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph import tangents
from jaxsph.batch import member_mapping, sweep
from jaxsph.diagnostics import ProfileObserver
from jaxsph.simulate import simulate
from jaxsph.stacked import check_shared_length

BASE = dict(depth=0.04, slope=0.004, rd=0.011, dp=0.004, length=0.04, jitter=0.1, datum="bed",
            velocity=lambda z: 0.3 * np.minimum(z / 0.02, 1.0))
OBS = ProfileObserver(n_bins=6)
DURATION = 0.012


def _batch():
    """Three members that differ in every parameter a pair term reads per particle (depth,
    mass, wake, C_s) and in those a particle reads (R_d, slope); the period is shared."""
    scene = jaxsph.channel(**BASE)
    m = float(scene.params.mass)
    return scene, sweep(scene, rd=[0.011, 0.008, 0.014], slope=[0.004, 0.002, 0.003],
                        depth=[0.04, 0.041, 0.039], mass=[m, 1.01 * m, 0.99 * m],
                        wake=[0.0, 0.1, 0.2], cs=[0.15, 0.12, 0.18])


def _run(mode, batch, **kw):
    return simulate(batch, duration=DURATION, observer=OBS, blocks_per_chunk=1, mapping=mode,
                    **kw)


@pytest.mark.slow
def test_stacked_members_run_as_the_mapped_members_do():
    """Measured: velocities within 3.7e-6 of 0.30 m/s, the same steps and clocks."""
    _, batch = _batch()
    a = _run("map", batch)
    b = _run("stacked", batch)
    np.testing.assert_array_equal(a.flags, 0)
    np.testing.assert_array_equal(b.flags, a.flags)
    np.testing.assert_array_equal(b.steps, a.steps)
    np.testing.assert_allclose(b.time, a.time, rtol=1e-6)
    scale = float(np.abs(np.asarray(a.state.vel)).max())
    # float32 round-off of pair sums taken in another order (measured: 1e-6 of 0.3 m/s)
    np.testing.assert_allclose(np.asarray(b.state.vel), np.asarray(a.state.vel), rtol=0,
                               atol=1e-4 * scale)
    for k in a.accum:
        np.testing.assert_allclose(np.asarray(b.accum[k]), np.asarray(a.accum[k]), rtol=1e-4,
                                   atol=1e-6)


@pytest.mark.slow
def test_stacked_tangents_and_a_resumed_stacked_run_equal_the_mapped_ones():
    _, batch = _batch()
    one = tangents.directions(lambda rd=0.011, dtype=None: jaxsph.channel(
        **{**BASE, "rd": rd}, dtype=dtype), {"rd": 0.011})
    m = batch.params.rd.shape[0]
    def each(tree):
        return jax.tree.map(lambda a: jnp.broadcast_to(a, (m,) + a.shape), tree)

    dirs = tangents.Directions(each(one.state), each(one.params), one.names)
    a = _run("map", batch, tangent=dirs)
    b = _run("stacked", batch, tangent=dirs)
    ta, tb = np.asarray(a.tangent.state.vel), np.asarray(b.tangent.state.vel)
    assert np.abs(ta).max() > 0  # the tangent moved
    np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-3 * np.abs(ta).max())
    for k in a.tangent.accum:
        ga, gb = np.asarray(a.tangent.accum[k]), np.asarray(b.tangent.accum[k])
        np.testing.assert_allclose(gb, ga, rtol=0, atol=1e-3 * max(np.abs(ga).max(), 1e-12))
    # resumed from the mapped run's carry half way: a checkpoint's carry is the same either way
    kept = {}
    simulate(batch, duration=DURATION / 2, observer=OBS, blocks_per_chunk=1, mapping="map",
             callback=lambda info: kept.update(carry=info["carry"], time=info["time"]))
    rest = simulate(batch, duration=DURATION, observer=OBS, blocks_per_chunk=1,
                    mapping="stacked", carry=kept["carry"], time_offset=kept["time"],
                    t_end=DURATION)
    c = _run("map", batch)
    np.testing.assert_allclose(np.asarray(rest.state.vel), np.asarray(c.state.vel), rtol=0,
                               atol=1e-4 * float(np.abs(np.asarray(c.state.vel)).max()))


def test_stacked_members_must_share_their_period():
    scene = jaxsph.channel(**BASE)
    with pytest.raises(ValueError, match="share their period"):
        check_shared_length(sweep(scene, length=[0.04, 0.05]).params)
    check_shared_length(sweep(scene, rd=[0.01, 0.02]).params)


def test_the_environment_selects_the_mapping(monkeypatch):
    monkeypatch.delenv("JAXSPH_BATCH", raising=False)
    assert member_mapping() == ("map" if jax.default_backend() == "cpu" else "vmap")
    monkeypatch.setenv("JAXSPH_BATCH", "stacked")
    assert member_mapping() == "stacked"
    monkeypatch.setenv("JAXSPH_BATCH", "stack")
    with pytest.raises(ValueError, match="JAXSPH_BATCH"):
        member_mapping()
