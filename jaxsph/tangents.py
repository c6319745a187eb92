"""Forward-mode sensitivities of a run: the tangent of the whole state, carried beside it.

    dirs = directions(lambda rd: channel(..., rd=rd), {"rd": 0.011})   # d(scene)/d(R_d)
    res = simulate(scene, duration=30.0, observer=obs, tangent=dirs)
    res.tangent.accum            # d(accumulator)/d(R_d): of the window-averaged profile
    res.tangent.state.vel        # d(velocities)/d(R_d) at the end of the run

A parameter theta (R_d; or C_d, S0, H) enters a run twice: through `Params`, which every step
reads, and through the scene that the run starts from (the model's depth D = H + R_d in the
crest datum moves every particle row, their masses and hydrostatic densities; a column start
depends on R_d). `directions` gives both: d(Params)/d(theta) and d(State)/d(theta) of the
scene builder, by central differences of two scenes built in float64 at theta (1 +- step) with
the same particle rows (the builder is host numpy; its outputs are linear or smooth in theta at
fixed rows). `simulate(..., tangent=dirs)` then runs `jax.jvp` of each compiled chunk, so that
the state's tangent is carried through every step beside the state: the cost is a fixed
multiple of the plain run, and no memory grows with the number of steps (unlike reverse mode,
`calibration.sph`, whose horizon is a few 10^4 steps).

Several directions (R_d and C_d, say) are one batched jvp: the primal run is done once and the
tangents ride on a leading axis of length k.

**The time step (Choice).** By default the CFL step passes no derivative (`time_step="frozen"`,
`integrate.make_step`'s frozen_dt): the tangent is that of the run along its own sequence of
steps. A traced step also differentiates where each step lands in time, which in a steady flow
is noise: its tangent is the state's time derivative times d(t_n)/d(theta), and t_n is a sum
over every step taken. "traced" keeps it, for comparison (benchmarks/tangent_convergence.py).

**The particles' paths (Choice, per use).** `positions="followed"` (default) is the exact tangent
of the discrete run; over a long run it grows exponentially, because the paths are chaotic
(benchmarks/tangent_convergence.py: S003H80 to 1e22 1/s in 20 s). "frozen" holds them (the
displacements pass no derivative): stable, and 0.3 to 2.5 % below the central difference of the
steady flow's dU/dR_d at 4 mm; the gradient calibration's choice. "relaxed" follows them within
each chunk and relaxes the positions' tangent towards the scene's between chunks over
`RELAX_TIME` (`relax`): five of six cases within 1 % of the central difference, bounded while
RELAX_TIME stays below the paths' Lyapunov time (docs/results.md, "Exact derivatives").

What a tangent cannot see: the neighbour lists, the cell order, the surface ghosts' selection and
the profile bins are integer choices, held fixed within each step (their kernels go to zero
smoothly at the cutoff, so nothing jumps there); a particle that changes bin carries its own
velocity's tangent into the new bin, not the jump of the bin mean.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.batch import member_mapping, over_members, stackable
from jaxsph.integrate import BoundChunk, Carry, make_chunk, static_config
from jaxsph.stacked import Stacked
from jaxsph.state import Params, State

TIME_STEPS = ("frozen", "traced")
POSITIONS = ("followed", "frozen", "vertical", "relaxed")
_FROZEN = {"followed": False, "frozen": True, "vertical": "x", "relaxed": False}
# the relaxed tangent's time scale [s] (`relax`): below the particles' paths' Lyapunov time
# (the exact tangent's growth, benchmarks/tangent_convergence.py: e-folding about 0.4 s for
# S003H80 and 0.7 s for S002H60 at 4 mm), so that it stays bounded
RELAX_TIME = 0.25
DIRECTION_STEP = 1e-3  # relative step of the scene builder's central differences


class Tangent(NamedTuple):
    """d(what a run carries)/d(theta), one row per direction (leading axis k; a batch has its
    member axis first): the particle state and the observer's accumulator (None without one)."""

    state: State
    accum: Any


class Directions(NamedTuple):
    """Where a tangent run starts: d(State)/d(theta) of its scene and d(Params)/d(theta), each
    with a leading axis of k directions; `names` says which theta each is (static)."""

    state: State
    params: Params
    names: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.names)


def directions(build: Callable[..., Any], values: dict, *, step: float = DIRECTION_STEP,
               dtype=None) -> Directions:
    """d(scene)/d(theta) for each named parameter, by central differences of the builder (or
    one-sided ones beside a jump of its rows).

    Args:
      build: keyword arguments -> Scene (e.g. `lambda **kw: channel(**{**base, **kw})`); called
        with each name at value (1 +- step), inside `jax.enable_x64`, with dtype=float64.
      values: {name: value} of the parameters to differentiate (names of `build`'s keywords,
        which need not be Params fields: "rd" also moves a crest datum's rows).
      step: relative step of the differences.
      dtype: the run's float dtype (default: JAX's default float).

    Where one side of the step changes the scene's particle rows (a depth within the step of a
    half-integer of d_p, where the rows jump), the difference is taken one-sided, on the side
    that keeps the rows of the scene at theta; ValueError if both sides change them.
    """
    if not values:
        raise ValueError("directions() needs at least one parameter, e.g. {'rd': 0.01}")
    dtype = dtype or jnp.zeros(()).dtype
    rows_s, rows_p = [], []

    def same(a, b):
        return (a.n_particles == b.n_particles and a.state.pos.shape == b.state.pos.shape
                and np.array_equal(np.asarray(a.tags.kind), np.asarray(b.tags.kind)))

    with jax.enable_x64(True):
        for name, v in values.items():
            h = step * max(abs(float(v)), 1e-12)
            mid = build(**{name: float(v)}, dtype=jnp.float64)
            up = build(**{name: float(v) + h}, dtype=jnp.float64)
            dn = build(**{name: float(v) - h}, dtype=jnp.float64)
            span = 2.0 * h
            if not same(up, mid) and not same(dn, mid):
                raise ValueError(
                    f"{name} = {v} +- {h:.3g} changes the scene's particles (rows or capacity) on"
                    f" both sides; take a smaller step than {step:g}")
            if not same(up, mid):
                up, span = mid, h
            elif not same(dn, mid):
                dn, span = mid, h
            active = np.asarray(up.tags.active)[..., None]

            def diff(a, b, act=active, span=span):
                d = (np.asarray(a, np.float64) - np.asarray(b, np.float64)) / span
                if d.ndim and d.shape[: act.ndim - 1] == act.shape[:-1]:  # per-particle
                    d = np.where(act.reshape(act.shape[:-1] + (1,) * (d.ndim - act.ndim + 1)),
                                 d, 0.0)
                return d

            rows_s.append(jax.tree.map(diff, up.state, dn.state))
            rows_p.append(jax.tree.map(diff, up.params, dn.params))
    stack = lambda *a: jnp.asarray(np.stack(a), dtype)  # noqa: E731
    return Directions(state=jax.tree.map(stack, *rows_s), params=jax.tree.map(stack, *rows_p),
                      names=tuple(values))


def stack_directions(dirs) -> Directions:
    """The Directions of a batch's members (as `batch.stack` stacks their scenes), each padded
    to the batch's capacity with zeros."""
    dirs = list(dirs)
    names = {d.names for d in dirs}
    if len(names) != 1:
        raise ValueError("every member of a batch needs the same directions (names)")
    n = max(d.state.rho.shape[-1] for d in dirs)

    def pad(a):
        a = jnp.asarray(a)
        if a.ndim >= 2 and a.shape[1] != n:
            widths = [(0, 0)] * a.ndim
            widths[1] = (0, n - a.shape[1])
            a = jnp.pad(a, widths)
        return a

    states = [jax.tree.map(pad, d.state) for d in dirs]
    return Directions(state=jax.tree.map(lambda *a: jnp.stack(a), *states),
                      params=jax.tree.map(lambda *a: jnp.stack(a), *[d.params for d in dirs]),
                      names=names.pop())


def zero_accum(accum, k: int):
    """A zero tangent of an observer's accumulator for k directions."""
    if accum is None:
        return None
    return jax.tree.map(lambda a: jnp.zeros((k,) + jnp.shape(a), jnp.asarray(a).dtype), accum)


def start(carry: Carry, dirs: Directions, batched: bool) -> Tangent:
    """The tangent at a run's start: the scene's, and a zero accumulator."""
    if batched:
        acc = None if carry.accum is None else jax.tree.map(
            lambda a: jnp.zeros((a.shape[0], dirs.size) + a.shape[1:], a.dtype), carry.accum)
    else:
        acc = zero_accum(carry.accum, dirs.size)
    return Tangent(state=dirs.state, accum=acc)


def relax(tan: Tangent, target, elapsed, relax_time: float) -> Tangent:
    """The "relaxed" tangent's step between chunks: the positions' tangent moved back towards
    the scene's (target, `Directions.state.pos`) by exp(-elapsed / relax_time), elapsed the
    chunk's simulated time per member [s]; the velocities', densities' and accumulator's
    tangents are left as the chunk made them.

    Why: the exact tangent grows exponentially through the particles' paths (chaotic: the
    followed tangent of S003H80 reaches 1e22 1/s in 20 s), and holding the paths ("frozen")
    leaves out the arrangement's own response to the parameter (0.3 to 2.5 % of dU/dR_d). The
    relaxed tangent keeps each path's response over about relax_time, shorter than the paths'
    Lyapunov time, and so stays bounded (benchmarks/tangent_convergence.py --positions relaxed,
    docs/results.md "Exact derivatives")."""
    f = np.exp(-np.asarray(elapsed, np.float64) / relax_time)
    pos = tan.state.pos
    f = jnp.asarray(f.reshape(f.shape + (1,) * (pos.ndim - f.ndim)), pos.dtype)
    return tan._replace(state=tan.state._replace(pos=target + f * (pos - target)))


def check_options(time_step: str, positions: str) -> None:
    """Raises ValueError for an unknown tangent option."""
    if time_step not in TIME_STEPS:
        raise ValueError(f"unknown time_step {time_step!r} for a tangent run; expected one of"
                         f" {', '.join(TIME_STEPS)}")
    if positions not in POSITIONS:
        raise ValueError(f"unknown positions {positions!r} for a tangent run; expected one of"
                         f" {', '.join(POSITIONS)}")


def make_tangent_chunk(cfg, n_blocks: int, observer=None, boundary=None,
                       time_step: str = "frozen", positions: str = "followed", stack=None):
    """Returns chunk(carry, tangent, params, dparams) -> (carry, tangent): `make_chunk`'s chunk
    and its forward-mode derivative along k directions (tangent and dparams with a leading axis
    of k; with `stack`, a stacked batch's chunk, after the member axis). The primal is computed
    once for all directions."""
    check_options(time_step, positions)
    chunk = make_chunk(cfg, n_blocks, observer, boundary, frozen_dt=time_step == "frozen",
                       frozen_positions=_FROZEN[positions], stack=stack)
    axis = 0 if stack is None else 1

    def run(carry: Carry, tan: Tangent, params: Params, dparams: Params, rebuild_every=None):
        def f(state, accum, p):
            out = chunk(carry._replace(state=state, accum=accum), p, rebuild_every)
            return (out.state, out.accum), out

        def one(ts, ta, dp):
            _, (dst, dacc), out = jax.jvp(f, (carry.state, carry.accum, params), (ts, ta, dp),
                                          has_aux=True)
            return out, Tangent(dst, dacc)

        if jnp.shape(dparams.rd)[axis] == 1:  # one direction: no batching (a smaller program)
            first = functools.partial(jax.tree.map, lambda a: jnp.take(a, 0, axis))
            out, t = one(first(tan.state), first(tan.accum), first(dparams))
            return out, jax.tree.map(lambda a: jnp.expand_dims(a, axis), t)
        return jax.vmap(one, in_axes=(axis, axis, axis), out_axes=(None, axis))(
            tan.state, tan.accum, dparams)

    return run


def compiled_tangent_chunk(cfg, n_blocks: int, observer, batched: bool, boundary=None,
                           mode: str | None = None, time_step: str = "frozen",
                           positions: str = "followed"):
    """The jitted tangent chunk (mapped over a batch's members as `batch.over_members` says) at
    cfg.rebuild_every; like `simulate.compiled_chunk`, one program serves every rebuild
    interval. A relaxed tangent's chunk is the followed one (it relaxes between chunks), and
    shares its compiled program."""
    check_options(time_step, positions)
    mode = (mode or member_mapping()) if batched else None  # (resolved before the cache)
    program = _compiled_tangent_chunk(static_config(cfg), n_blocks, observer, batched, boundary,
                                      mode, time_step,
                                      "followed" if positions == "relaxed" else positions)
    return BoundChunk(program, np.int32(cfg.rebuild_every))


@functools.lru_cache(maxsize=32)
def _compiled_tangent_chunk(cfg, n_blocks, observer, batched, boundary, mode, time_step,
                            positions):
    if batched and stackable(cfg, boundary, mode):
        return jax.jit(make_tangent_chunk(cfg, n_blocks, observer, boundary, time_step,
                                          positions, stack=Stacked(cfg)))
    fn = make_tangent_chunk(cfg, n_blocks, observer, boundary, time_step, positions)
    if batched:
        fn = over_members(fn, in_axes=(0, 0, 0, 0, None), mode=mode)
    return jax.jit(fn)


def pad_tangent(tan, old: int, new: int, batched: bool):
    """The tangent (or any tree of its arrays) with `new - old` zero slots appended (after a
    capacity regrowth)."""
    axis = 2 if batched else 1

    def pad(a):
        if not hasattr(a, "ndim") or a.ndim <= axis or a.shape[axis] != old:
            return a
        widths = [(0, 0)] * a.ndim
        widths[axis] = (0, new - old)
        return jnp.pad(a, widths)

    if not isinstance(tan, Tangent):
        return jax.tree.map(pad, tan)
    return Tangent(state=jax.tree.map(pad, tan.state), accum=jax.tree.map(pad, tan.accum))
