"""Forward-mode tangents of a run (`jaxsph.tangents`): the scene's derivative, the tangent
through each scheme option against central differences, and a resumed tangent run."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph import io, tangents
from jaxsph.diagnostics import ProfileObserver
from jaxsph.simulate import simulate
from jaxsph.state import FLUID, RHO0

# a small crest-datum channel: D = H + R_d = 12.75 d_p (13 rows), 10 columns
BASE = dict(depth=0.04, slope=0.004, dp=0.004, length=0.04, jitter=0.1,
            velocity=lambda z: 0.3 * np.minimum(z / 0.02, 1.0))
RD = 0.011
OBS = ProfileObserver(n_bins=6)
# every scheme option in two configurations (the default's and the other value of each), each
# one compiled tangent program; the differences run the same program (its primal part). The k17
# one follows the particles' paths (the exact tangent); the consistent one (slow; its steps are
# checked exactly in the default run below) holds them (the calibration's tangent,
# `jaxsph.tangents`), where the differences agree to the paths' share
CONFIGS = {
    "consistent-leapfrog-cfl": pytest.param(
        dict(scheme="consistent", integrator="leapfrog", cfl=1.0, sound_speed=6.0,
             normal_gravity=0.25),
        marks=pytest.mark.slow),  # (95 s, most of it compiling; the default run checks the
    # consistent scheme's steps below, `test_tangent_through_the_consistent_schemes_steps`)
    "k17-pc-smagorinsky-fixed-dt": dict(
        scheme="k17", integrator="predictor-corrector", turbulence="smagorinsky", dt=2e-4,
        reorder=False),
}
POSITIONS = {"consistent-leapfrog-cfl": "frozen", "k17-pc-smagorinsky-fixed-dt": "followed"}


def _config(name):
    c = CONFIGS[name]
    return c if isinstance(c, dict) else c.values[0]


def _builder(cfg):
    def build(rd=RD, dtype=None):
        return jaxsph.channel(rd=rd, dtype=dtype, **BASE, **cfg)

    return build


def _mean_u(state, tags):
    fluid = np.asarray((tags.kind == FLUID) & tags.active)
    return float(np.asarray(state.vel)[fluid, 0].mean())


def test_tangent_through_the_consistent_schemes_steps():
    """The consistent scheme's options (corrected gradients, surface ghosts mirrored about the
    traced depth, delta-SPH, shifting with its cap, the extrapolated bed and no-slip wall, the
    Laplacian SPS form, the 2-point drag), the leapfrog and its traced CFL step: jax.jvp of 10
    steps on one neighbour list against central differences of the same steps at R_d +- 1e-6 m
    (scenes rebuilt: the crest datum's depth moves every row). A smaller program than a chunk's,
    so the default run can afford it."""
    from jax import lax

    from jaxsph.ghosts import build as build_list
    from jaxsph.integrate import make_step
    from jaxsph.physics.rates import compute_rates

    build = _builder(_config("consistent-leapfrog-cfl"))
    sc = build()
    cfg, tags = sc.cfg, sc.tags
    nbrs = build_list(sc.state.pos, tags, sc.params, cfg)
    step = make_step(cfg)
    fluid = np.asarray((tags.kind == FLUID) & tags.active)

    @jax.jit
    def run(state, params):
        def body(c, _):
            st, last = c
            new, _, rates = step(st, tags, nbrs, params, jnp.asarray(1.0), last)
            return (new, rates), None

        (st, _), _ = lax.scan(body, (state, compute_rates(state, tags, nbrs, params, cfg)),
                              None, length=10)
        return st

    d = tangents.directions(build, {"rd": RD}, dtype=jnp.float64)
    first = lambda t: jax.tree.map(lambda a: a[0], t)  # noqa: E731
    out, tan = jax.jvp(run, (sc.state, sc.params), (first(d.state), first(d.params)))
    eps = 1e-6
    up, dn = (run(build(RD + sg * eps).state, build(RD + sg * eps).params) for sg in (1, -1))
    for field in ("vel", "rho", "pos"):
        fd = (np.asarray(getattr(up, field)) - np.asarray(getattr(dn, field))) / (2 * eps)
        t = np.asarray(getattr(tan, field))
        scale = np.abs(fd[fluid]).max()
        assert scale > 0, field
        np.testing.assert_allclose(t[fluid], fd[fluid], atol=1e-4 * scale, err_msg=field)
    mean = float(np.asarray(tan.vel)[fluid, 0].mean())
    assert abs(mean) > 0.05  # R_d matters, through the drag and the depth


def test_directions_of_a_crest_datum_scene():
    """d(scene)/dR_d at fixed rows: the crest datum deepens the model by dR_d, every row moves in
    proportion to its height, each particle's mass by rho_0 dx / n_rows."""
    build = _builder(_config("consistent-leapfrog-cfl"))
    sc = build()
    d = tangents.directions(build, {"rd": RD}, dtype=jnp.float64)
    assert d.names == ("rd",)
    assert float(d.params.rd[0]) == pytest.approx(1.0, rel=1e-9)
    assert float(d.params.depth[0]) == pytest.approx(1.0, rel=1e-9)
    assert float(d.params.slope[0]) == 0.0
    n_rows = jaxsph.row_count(float(sc.params.depth), BASE["dp"])
    dx = BASE["length"] / round(BASE["length"] / BASE["dp"])
    assert float(d.params.mass[0]) == pytest.approx(RHO0 * dx / n_rows, rel=1e-6)
    fluid = np.asarray(sc.tags.kind) == FLUID
    dz = np.asarray(d.state.pos)[0, fluid, 1]
    z = np.asarray(sc.state.pos)[fluid, 1]
    # (the lattice's share of z scales with D; the jitter does not move)
    assert np.all(dz > 0) and np.all(dz < 1.0 + 1e-9)
    assert np.corrcoef(dz, z)[0, 1] > 0.99
    assert np.all(np.asarray(d.state.pos)[0, :, 0] == 0.0)  # x does not depend on R_d


def test_directions_beside_a_jump_of_the_rows_are_one_sided():
    # D = 0.04 + R_d on a half-integer of d_p (12.5 rows: 13, the tie rounds up): a step down
    # loses a row, so the difference is taken upwards; a step of more than a row either way
    # has no side left
    build = _builder({})
    d = tangents.directions(build, {"rd": 0.01}, step=0.01, dtype=jnp.float64)
    assert float(d.params.depth[0]) == pytest.approx(1.0, rel=1e-9)
    with jax.enable_x64(True):
        a, b = build(rd=0.0101, dtype=jnp.float64), build(rd=0.01, dtype=jnp.float64)
    fwd = (np.asarray(a.state.pos) - np.asarray(b.state.pos)) / 1e-4
    np.testing.assert_allclose(np.asarray(d.state.pos)[0], fwd, rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="both sides"):
        tangents.directions(build, {"rd": 0.01}, step=0.5)


@pytest.mark.parametrize("name", [k if isinstance(v, dict) else pytest.param(k, marks=v.marks)
                                  for k, v in CONFIGS.items()])
def test_tangent_matches_central_differences(name):
    """Guards forward-mode tangents against central differences (the consistent leapfrog CFL
    variant is slow, about 95 s, most of it compiling; the default run checks the consistent
    scheme's steps in `test_tangent_through_the_consistent_schemes_steps`). The tangent of 60
    steps (two chunks) against central differences of the same runs at R_d +- 1e-6 m (scenes
    rebuilt, so the crest datum's depth moves too), for the mean velocity and the observer's
    binned sums; time_step "traced" where the CFL step varies."""
    cfg = _config(name)
    build = _builder(cfg)
    time_step = "traced" if cfg.get("dt") is None else "frozen"
    positions = POSITIONS[name]
    sc = build()
    dirs = tangents.directions(build, {"rd": RD}, dtype=jnp.float64)

    def go(scene, duration):
        return simulate(scene, duration=duration, observer=OBS, blocks_per_chunk=1,
                        tangent=tangents.directions(build, {"rd": float(scene.params.rd)},
                                                    dtype=jnp.float64)
                        if scene is not sc else dirs, time_step=time_step, positions=positions)

    duration = 0.012 if cfg.get("dt") else 0.04  # (about 60 steps: two chunks)
    r = go(sc, duration)
    assert r.tangent is not None
    steps = int(r.steps)
    assert steps > 30
    eps = 1e-6
    # (on the scene's own grid: a rebuilt scene's grid edge moves with its rows, and a new
    # Config would compile anew)
    up, dn = (go(dataclasses.replace(build(RD + sg * eps), cfg=sc.cfg), duration)
              for sg in (1, -1))
    assert int(up.steps) == int(dn.steps) == steps
    fd = (_mean_u(up.state, up.tags) - _mean_u(dn.state, dn.tags)) / (2 * eps)
    fluid = np.asarray((sc.tags.kind == FLUID) & sc.tags.active)
    tan = float(np.asarray(r.tangent.state.vel)[0, fluid, 0].mean())
    assert abs(tan) > 0.05  # R_d matters, through the drag and the depth
    fd_acc = (np.asarray(up.accum["u"]) - np.asarray(dn.accum["u"])) / (2 * eps)
    t_acc = np.asarray(r.tangent.accum["u"])[0]
    if positions == "followed":  # the exact derivative of the discrete run
        assert tan == pytest.approx(fd, rel=1e-4)
        np.testing.assert_allclose(t_acc[:3], fd_acc[:3], rtol=1e-3, atol=1e-9)
    else:  # the paths held: their tangent is the scene's, and over 60 steps they matter little
        np.testing.assert_array_equal(np.asarray(r.tangent.state.pos), np.asarray(dirs.state.pos))
        assert tan == pytest.approx(fd, rel=1e-2)
        assert tan != pytest.approx(fd, rel=1e-6)  # (but they do matter)
    assert np.all(np.isfinite(np.asarray(r.tangent.state.pos)))
    assert np.all(np.isfinite(np.asarray(r.tangent.state.rho)))


def test_resumed_tangent_run_is_bit_identical(tmp_path):
    """A tangent run stopped after one chunk, its carry and tangent written to a checkpoint and
    read back, ends where the uninterrupted run ends, to the bit."""
    cfg = _config("k17-pc-smagorinsky-fixed-dt")  # (the program of the test above)
    build = _builder(cfg)
    sc = build()
    dirs = tangents.directions(build, {"rd": RD}, dtype=jnp.float64)
    kept = {}

    def keep(info):
        if "carry" not in kept:
            kept.update(carry=info["carry"], tangent=info["tangent"], time=info["time"],
                        steps=info["steps"], flags=info["flags"], cfg=info["cfg"])

    full = simulate(sc, duration=0.012, observer=OBS, blocks_per_chunk=1, tangent=dirs,
                    callback=keep)
    assert float(kept["time"]) < 0.012  # the run took more than one chunk
    path = str(tmp_path / "ck.h5")
    io.write_checkpoint(path, carry=kept["carry"], time=kept["time"], steps=kept["steps"],
                        flags=kept["flags"], cfg=kept["cfg"], inputs={}, series={},
                        tangent=kept["tangent"])
    ck = io.read_checkpoint(path)
    carry = io.carry_from_dict(ck["carry"], jnp.float64)
    tan = io.tangent_from_dict(ck["tangent"], jnp.float64)
    sc2 = dataclasses.replace(sc, cfg=sc.cfg.replace(**{k: ck["config"][k] for k in (
        "cell_capacity", "max_neighbors", "rebuild_every", "skin")}))
    rest = simulate(sc2, duration=0.012, observer=OBS, blocks_per_chunk=1, tangent=dirs,
                    tangent_carry=tan, carry=carry, time_offset=float(ck["time"]), t_end=0.012)
    for a, b in zip(full.tangent.state, rest.tangent.state, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for k in full.tangent.accum:
        np.testing.assert_array_equal(np.asarray(full.tangent.accum[k]),
                                      np.asarray(rest.tangent.accum[k]))
    np.testing.assert_array_equal(np.asarray(full.state.vel), np.asarray(rest.state.vel))


def test_the_relaxed_tangent_relaxes_the_positions_between_chunks():
    """positions="relaxed": each chunk is the exact tangent (the followed run's program), and
    between chunks the positions' tangent moves back towards the scene's by exp(-t / tau); the
    velocities' tangent is the chunk's. A very long tau is the followed tangent."""
    cfg = _config("k17-pc-smagorinsky-fixed-dt")  # (the program of the tests above)
    build = _builder(cfg)
    sc = build()
    dirs = tangents.directions(build, {"rd": RD}, dtype=jnp.float64)
    first = {}

    def run(positions, **kw):
        seen = []
        r = simulate(sc, duration=0.012, observer=OBS, blocks_per_chunk=1, tangent=dirs,
                     positions=positions, callback=lambda i: seen.append(i), **kw)
        first[positions, kw.get("relax_time")] = seen[0]
        return r

    followed = run("followed")
    tau = 0.002
    run("relaxed", relax_time=tau)
    same = run("relaxed", relax_time=1e9)
    f, r = first["followed", None], first["relaxed", tau]
    t1 = float(f["time"])
    pos0 = np.asarray(dirs.state.pos)
    moved = np.asarray(f["tangent"].state.pos) - pos0
    assert np.abs(moved).max() > 0  # the paths' tangent moved in the first chunk
    np.testing.assert_allclose(np.asarray(r["tangent"].state.pos) - pos0,
                               np.exp(-t1 / tau) * moved, rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(r["tangent"].state.vel),
                                  np.asarray(f["tangent"].state.vel))
    np.testing.assert_allclose(np.asarray(same.tangent.state.vel),
                               np.asarray(followed.tangent.state.vel), rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="relax_time"):
        simulate(sc, duration=0.001, tangent=dirs, positions="relaxed", relax_time=0.0)


def test_time_step_option_is_checked():
    sc = _builder({})()
    d = tangents.directions(_builder({}), {"rd": RD}, dtype=jnp.float64)
    with pytest.raises(ValueError, match="time_step"):
        simulate(sc, duration=0.001, tangent=d, time_step="exact")


@pytest.mark.slow  # (about 5 minutes: three 4 mm runs of 3 s and one compiled tangent program)
def test_the_calibrations_2d_derivative_matches_central_differences():
    """dU/dR_d of a calibration run (`run_ensemble(..., tangent=True)`: S004H40, 4 mm, 10
    columns, c_0 = 6 m/s, the paths held) within 2 % of the central difference of two runs at
    R_d (1 +- 1 %) from the same start (benchmarks/tangent_convergence.py does 30 s)."""
    from calibration.ensemble import EnsembleSettings, run_ensemble
    from calibration.newton import GRADIENT_TANGENT
    from jaxsph.runner import ChannelSpec

    rd = 0.011
    s = EnsembleSettings(duration=3.0, window=1.0, members=1, asymptote=False, dtype="float32")
    spec = ChannelSpec.from_case("S004H40", rd=rd)
    t = run_ensemble([spec], s, tangent=True, tangent_options=GRADIENT_TANGENT, log=None)
    pm = [dataclasses.replace(spec, rd=rd * (1 + sg * 0.01)) for sg in (1, -1)]
    p = run_ensemble(pm, s, log=None)
    fd = (p.bulk[0, 0] - p.bulk[1, 0]) / (0.02 * rd)
    assert fd < 0
    assert t.dbulk[0, 0] == pytest.approx(fd, rel=0.02)
