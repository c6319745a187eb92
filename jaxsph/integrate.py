"""Time integration: the predictor-corrector step, compiled chunks of steps, and the host loop.

Structure of one compiled chunk (its lengths static, so it vmaps without data-dependent control
flow):
    chunk = n_blocks x block,  block = shepard_every steps, the neighbour list rebuilt before
    every rebuild_every-th of them (an argument of the chunk, not of the program), and the
    Shepard filter at the block's end (every 30 steps).

Time is carried as the time left to the end of the run at the chunk's start (`t_left`, set by the
host, which keeps absolute time in float64) and the time elapsed within the chunk: a float32 clock
summed over 10^6 steps would drift, a clock summed over one chunk does not. A step
never overshoots: dt = min(dt_CFL, t_left), so a scene that has reached its end time stops exactly
there while the others in its batch go on. A scene that becomes unstable keeps its last good state
and stops (dt = 0), and its status flags say why; the others are unaffected.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxsph import ghosts, neighbors, status
from jaxsph.physics.rates import Rates, compute_rates, drift_rates, shepard_density
from jaxsph.state import BED, FLUID, Config, Params, State, Tags, squared_norm


class Carry(NamedTuple):
    """What a chunk carries from step to step (per scene)."""

    state: State
    tags: Tags  # kinds and active mask (they change only at open boundaries)
    placed: jax.Array  # bool [N], slots placed anew since the last list rebuild
    t_left: jax.Array  # simulated time left until the end of the run at the chunk's start [s]
    elapsed: jax.Array  # simulated time since the chunk's start [s]
    flags: jax.Array  # int32 status bits
    steps: jax.Array  # int32 steps taken with dt > 0 in this chunk
    fail_elapsed: jax.Array  # elapsed when the scene became unstable (-1 if it did not)
    max_count: jax.Array  # int32 largest neighbour count seen (sizes a regrown list)
    max_cell: jax.Array  # int32 fullest grid cell seen (sizes a regrown grid)
    accum: Any  # diagnostics accumulator pytree (or None)


def cfl_time_step(state: State, tags: Tags, rates: Rates, params: Params, cfg: Config):
    """dt = C min(h / (c0 + max|u|), sqrt(h / max|a|), h^2 / max(nu_0 + nu_t)), fluid particles."""
    fluid = (tags.kind == FLUID) & tags.active
    h = cfg.h
    umax = jnp.sqrt(jnp.max(jnp.where(fluid, squared_norm(state.vel), 0.0)))
    amax = jnp.sqrt(jnp.max(jnp.where(fluid, squared_norm(rates.acc), 0.0)))
    numax = params.nu + jnp.max(jnp.where(fluid, rates.nu_t, 0.0))
    dt = jnp.minimum(h / (cfg.sound_speed + umax), jnp.sqrt(h / jnp.maximum(amax, 1e-30)))
    return cfg.cfl * jnp.minimum(dt, h * h / numax)


def _moved(dpos, frozen):
    """A particle displacement [N, 2]; with frozen positions (True) it passes no derivative, so
    that the positions' tangent stays the scene's (`make_step`); with "x" only its streamwise
    part is held."""
    if frozen == "x":
        return jnp.stack([lax.stop_gradient(dpos[:, 0]), dpos[:, 1]], -1)
    return lax.stop_gradient(dpos) if frozen else dpos


def _advance(state: State, base: State, rates: Rates, moving, evolving, dt, frozen=False):
    """base + dt * rates for moving (fluid) particles' x and u, evolving particles' rho."""
    pos = jnp.where(moving[:, None], base.pos + _moved(dt * state.vel, frozen), base.pos)
    vel = jnp.where(moving[:, None], base.vel + dt * rates.acc, base.vel)
    rho = jnp.where(evolving, base.rho + dt * rates.drho, base.rho)
    return State(pos, vel, rho)


def _wrap(state: State, params: Params, cfg: Config) -> State:
    if not cfg.periodic:
        return state
    x = jnp.mod(state.pos[:, 0], params.length)
    return state._replace(pos=state.pos.at[:, 0].set(x))


def shift(state: State, rates: Rates, moving, dt, params: Params, cfg: Config,
          frozen: bool = False) -> State:
    """Particle shifting of scheme "consistent" (Lind et al. 2012): dr = -A h u_ref dt grad C
    for fluid particles, grad C = sum_b V_b grad_a W_ab (`Rates.grad_c`), with a fixed u_ref
    (`Config.shift_velocity`) and a smooth cap at shift_cap d_p per step,
    dr / sqrt(1 + |dr|^2 / cap^2), so that gradients pass through it. With surface ghosts grad C
    is complete at the surface, so no surface particle is treated apart. Without this the
    corrected pressure gradient is unstable on any disordered arrangement (a still, noisy column
    blew up within 20 to 30 steps in issue 13's prototype). Identity for scheme "k17"."""
    if not cfg.consistent or cfg.shift_a == 0:
        return state
    d = -cfg.shift_a * cfg.h * cfg.shift_velocity * dt * rates.grad_c
    cap = cfg.shift_cap * cfg.dp
    d = d / jnp.sqrt(1.0 + squared_norm(d)[:, None] / cap**2)
    pos = jnp.where(moving[:, None], state.pos + _moved(d, frozen), state.pos)
    return _wrap(state._replace(pos=pos), params, cfg)


def unstable_flags(state: State, tags: Tags, cfg: Config):
    """NONFINITE, DENSITY_BOUND and LEFT_DOMAIN bits of a state."""
    act = tags.active
    finite = jnp.all(
        jnp.where(act, jnp.isfinite(state.rho) & jnp.all(jnp.isfinite(state.pos), -1)
                  & jnp.all(jnp.isfinite(state.vel), -1), True)
    )
    dev = jnp.max(jnp.where(act, jnp.abs(state.rho / cfg.rho0 - 1.0), 0.0))
    z = state.pos[:, 1]
    inside = jnp.all(jnp.where(act, (z >= cfg.z_min) & (z <= cfg.z_max), True))
    flags = jnp.where(finite, 0, status.NONFINITE)
    flags |= jnp.where(dev > cfg.density_bound, status.DENSITY_BOUND, 0)
    flags |= jnp.where(inside, 0, status.LEFT_DOMAIN)
    return flags.astype(jnp.int32)


def make_step(cfg: Config, bed_slots: int = 0, frozen_dt: bool = False,
              frozen_positions: bool | str = False, stack=None):
    """Returns step(state, tags, nbrs, params, t_left, last) -> (state, dt, rates).

    stack: a `stacked.Stacked` for a batch's members stacked (arrays [M, N, ...], Params and dt
    [M]): the rates are evaluated on the stacked system and the rest is vmapped over members.

    bed_slots: the bed particles are in the first bed_slots slots (the chunk's cell order with
    the bed first), so that the extrapolated bed density is evaluated there only
    (`physics.rates.compute_rates`); 0: anywhere.
    frozen_dt: the CFL step passes no derivative (`lax.stop_gradient`): a derivative is then
    that of the run along its own sequence of steps, not of where each step lands in time
    (`jaxsph.tangents`). Values are unchanged.
    frozen_positions: the particles' displacements (advection and shifting) pass no
    derivative: the positions' tangent stays what the run started with (the scene's own, e.g.
    a crest datum's rows moving with R_d), and the tangent is that of the velocities and
    densities on the particles' own paths (`jaxsph.tangents`, where it is measured why); "x":
    only the streamwise displacements are held. Values are unchanged.

    cfg.integrator == "predictor-corrector" (the spec's scheme; `last` is unused): one Monaghan
    (1989) step, two evaluations of the rates,
        phi* = phi^n + dt/2 F(phi^n);  phi** = phi^n + dt/2 F(phi*);  phi^{n+1} = 2 phi** - phi^n,
    the time step from the first evaluation (CFL) or cfg.dt.

    cfg.integrator == "leapfrog": kick-drift-kick (Stormer-Verlet) with one evaluation per step;
    `last` holds the acceleration a^n of the state the step starts from (the previous step's
    evaluation):
        u' = u^n + dt/2 a^n;  x^{n+1} = x^n + dt u';  rho^{n+1} = rho^n + dt drho(x^{n+1}, u');
        a^{n+1} = a(x^{n+1}, u', rho^{n+1});  u^{n+1} = u' + dt/2 a^{n+1},
    one evaluation (`physics.rates.drift_rates`) giving drho and a^{n+1}. Density drifts with
    position, staggered against velocity; kicking density like velocity (both from the same
    rates) integrates the acoustic oscillation by explicit Euler and blows up within a few
    hundred steps (measured: a still tank at C = 0.25). The velocity-dependent forces
    (viscosity, SPS stress, drag) are evaluated with the half-step velocity u', the usual
    compromise of one-evaluation SPH integrators; the CFL step comes from a^n.

    Either way dt is clipped to t_left, and the returned rates are the step's last evaluation.
    """

    def time_step(state, tags, rates, params, t_left):
        if cfg.dt is None:
            dt = cfl_time_step(state, tags, rates, params, cfg)
        else:
            dt = jnp.asarray(cfg.dt, state.rho.dtype)
        dt = jnp.clip(dt, 0.0, t_left)
        return lax.stop_gradient(dt) if frozen_dt else dt

    def masks(tags):
        moving = (tags.kind == FLUID) & tags.active
        evolving = ((tags.kind == FLUID) | (tags.kind == BED)) & tags.active
        return moving, evolving

    each = _each(stack)
    fp = frozen_positions

    def rates_of(state, tags, nbrs, params):
        if stack is None:
            return compute_rates(state, tags, nbrs, params, cfg, bed_slots)
        return stack.rates(state, tags, nbrs, params, bed_slots)

    def half_step(state: State, tags: Tags, r0, params: Params, t_left):
        moving, evolving = masks(tags)
        dt = time_step(state, tags, r0, params, t_left)
        return dt, _advance(state, state, r0, moving, evolving, 0.5 * dt, fp)

    def full_step(state: State, half: State, tags: Tags, r1, params: Params, dt):
        moving, evolving = masks(tags)
        mid = _advance(half, state, r1, moving, evolving, 0.5 * dt, fp)
        new = State(*(2.0 * m - s for m, s in zip(mid, state, strict=True)))
        return shift(_wrap(new, params, cfg), r1, moving, dt, params, cfg, fp)

    def predictor_corrector(state: State, tags: Tags, nbrs, params: Params, t_left, last=None):
        r0 = rates_of(state, tags, nbrs, params)
        dt, half = each(half_step)(state, tags, r0, params, t_left)
        r1 = rates_of(half, tags, nbrs, params)
        return each(full_step)(state, half, tags, r1, params, dt), dt, r1

    def kick_drift(state: State, tags: Tags, params: Params, t_left, last):
        moving, _ = masks(tags)
        dt = time_step(state, tags, last, params, t_left)
        vel = jnp.where(moving[:, None], state.vel + 0.5 * dt * last.acc, state.vel)
        pos = jnp.where(moving[:, None], state.pos + _moved(dt * vel, fp), state.pos)
        return dt, _wrap(State(pos, vel, state.rho), params, cfg)

    def kick(drift: State, rho, r1, tags: Tags, params: Params, dt):
        moving, _ = masks(tags)
        vel = jnp.where(moving[:, None], drift.vel + 0.5 * dt * r1.acc, drift.vel)
        return shift(drift._replace(vel=vel, rho=rho), r1, moving, dt, params, cfg, fp)

    def leapfrog(state: State, tags: Tags, nbrs, params: Params, t_left, last=None):
        dt, drift = each(kick_drift)(state, tags, params, t_left, last)
        if stack is None:
            rho, r1 = drift_rates(drift, tags, nbrs, params, cfg, dt, bed_slots)
        else:
            rho, r1 = stack.drift_rates(drift, tags, nbrs, params, dt, bed_slots)
        return each(kick)(drift, rho, r1, tags, params, dt), dt, r1

    return leapfrog if cfg.integrator == "leapfrog" else predictor_corrector


class Observer(NamedTuple):
    """Diagnostics hook, accumulated inside the compiled loop.

    init(state, tags, params) -> accum;
    update(accum, state, tags, params, rates, dt, t_left) -> accum, called after every step with the
    new state, the rates of the step's corrector evaluation, the step's dt and the time left
    before it.
    Any hashable object with these two methods will do (see diagnostics.ProfileObserver).
    """

    init: Any
    update: Any


def make_chunk(cfg: Config, n_blocks: int, observer=None, boundary=None, remat: bool = False,
               frozen_dt: bool = False, frozen_positions: bool | str = False, stack=None):
    """Returns chunk(carry, params, rebuild_every=None) -> carry: n_blocks * shepard_every steps,
    one jit-able body.

    The list's rebuild interval is an argument, not part of the program: `rebuild_every` (an
    int32 scalar, a divisor of cfg.shepard_every; None: cfg.rebuild_every) may be traced, so that
    the host can change it between chunks without compiling again (`simulate.compiled_chunk`).
    Each step asks whether its list is due (a branch on the scan's own counter and the interval,
    the same for every member of a batch, so it stays a branch under vmap).

    Args:
      cfg: static configuration (cfg.rebuild_every is only the default interval).
      n_blocks: blocks of cfg.shepard_every steps per chunk.
      observer: diagnostics hook (see `Observer`), or None.
      boundary: open-boundary hook, or None for periodic ends: a hashable object with
        apply(state, tags, params, dt) -> (state, tags, flags, moved), called after every step to
        move buffer particles and change particles' roles; `moved` marks slots that were placed
        anew (spawned), which the skin check ignores (they are placed where no fluid particle can
        need them before the next rebuild). With the leapfrog, a buffer particle that becomes
        fluid carries a^n = 0 into its first step (buffer particles have no rates): a first half
        kick of zero, once per particle, where the predictor-corrector starts it afresh.
      remat: wrap each block (and, inside it, each step) in `jax.checkpoint`, so that a
        reverse-mode gradient through the chunk stores one carry per block and, while a block is
        differentiated, one per step, instead of every intermediate of every step (two extra
        forward passes).
      frozen_dt, frozen_positions: the time step, the particles' displacements pass no
        derivative (`make_step`).
      stack: a `stacked.Stacked`: the chunk of a whole batch (carry and params with a leading
        member axis), its lists and rates those of the members stacked into one system and the
        rest vmapped over members (periodic ends, scheme "consistent").

    Not jitted here, so that callers can vmap it first; see `simulate.compiled_chunk`.
    """
    block_steps = cfg.shepard_every
    if stack is not None and (boundary is not None or not cfg.consistent):
        raise ValueError("members are stacked with periodic ends and scheme 'consistent' only;"
                         " map them (JAXSPH_BATCH=map) otherwise")

    leapfrog = cfg.integrator == "leapfrog"
    reorder = cfg.reorder and boundary is None
    bed_first = reorder and cfg.bed_slots > 0 and cfg.bed_extrapolated
    step = make_step(cfg, bed_slots=cfg.bed_slots if bed_first else 0, frozen_dt=frozen_dt,
                     frozen_positions=frozen_positions, stack=stack)
    each = _each(stack)

    def build(c, params):
        if stack is None:
            return ghosts.build(c.state.pos, c.tags, params, cfg)
        return stack.build(c.state.pos, c.tags, params)

    def one_step(c, last, nbrs, params):
        alive = (c.flags & status.UNSTABLE) == 0
        t_left = jnp.where(alive, c.t_left - c.elapsed, 0.0)
        new, dt, rates = step(c.state, c.tags, nbrs, params, t_left, last)
        return each(after_step)(c, last, new, dt, rates, params, t_left)

    def after_step(c, last, new, dt, rates, params, t_left):
        """The step's boundary, status flags and observer (per member)."""
        tags = c.tags
        alive = (c.flags & status.UNSTABLE) == 0
        new_tags, bflags, placed = tags, jnp.zeros((), jnp.int32), c.placed
        if boundary is not None:
            new, new_tags, bflags, moved = boundary.apply(new, tags, params, dt)
            placed = placed | moved
        bad = unstable_flags(new, new_tags, cfg)
        failed_now = alive & (bad != 0)
        new = jax.tree.map(lambda a, b: jnp.where(failed_now, a, b), c.state, new)
        new_tags = jax.tree.map(lambda a, b: jnp.where(failed_now, a, b), tags, new_tags)
        if leapfrog:  # the rates of the state carried on (the last good one if this failed)
            last = jax.tree.map(lambda a, b: jnp.where(failed_now, a, b), last, rates)
        dt = jnp.where(failed_now, 0.0, dt)
        accum = c.accum
        if observer is not None:
            accum = observer.update(accum, new, new_tags, params, rates, dt, t_left)
        return c._replace(
            state=new,
            tags=new_tags,
            placed=placed,
            elapsed=c.elapsed + dt,
            flags=c.flags | jnp.where(failed_now, bad, 0) | bflags,
            steps=c.steps + (dt > 0).astype(jnp.int32),
            fail_elapsed=jnp.where(failed_now, c.elapsed, c.fail_elapsed),
            accum=accum,
        ), last

    def in_cell_order(c, last, perm, params):
        """cell order for a new list; perm[i]: the original slot of i"""
        bed = (c.tags.kind == BED) & c.tags.active if bed_first else None
        order = neighbors.cell_order(c.state.pos, c.tags.active, params.length, cfg, bed)
        return _permuted(c, order), _take(last, order), perm[order]

    def new_list(c, last, perm, params):
        """The particles in cell order (with cfg.reorder) and their neighbour list; its sizes and
        overflow flags go into the carry."""
        if reorder:
            c, last, perm = each(in_cell_order)(c, last, perm, params)
        nbrs = build(c, params)
        c = c._replace(placed=jnp.zeros_like(c.placed), flags=c.flags | nbrs.flags,
                       max_count=jnp.maximum(c.max_count, nbrs.max_count),
                       max_cell=jnp.maximum(c.max_cell, nbrs.max_cell))
        return c, last, perm, nbrs

    def end_list(c, nbrs, params):
        """The skin check of a list at the end of its life: did it miss a pair?"""
        keep = c.tags.active & ~c.placed
        if stack is None:
            flag = ghosts.skin_flag(c.state.pos, keep, nbrs, params, cfg)
        else:
            flag = stack.skin_flag(c.state.pos, keep, nbrs, params)
        return c._replace(flags=c.flags | flag)

    def block(cl, params, every):
        """shepard_every steps: a new list every `every` steps, then the Shepard filter."""
        c, last, perm = cl
        c, last, perm, nbrs = new_list(c, last, perm, params)

        def body(cl, j):
            def renew(cl):
                c, last, perm, nbrs = cl
                return new_list(end_list(c, nbrs, params), last, perm, params)

            cl = lax.cond((j > 0) & (j % every == 0), renew, lambda cl: cl, cl)
            c, last, perm, nbrs = cl
            c, last = one_step(c, last, nbrs, params)
            return (c, last, perm, nbrs), None

        body_fn = jax.checkpoint(body) if remat else body
        (c, last, perm, nbrs), _ = lax.scan(body_fn, (c, last, perm, nbrs),
                                            jnp.arange(block_steps, dtype=jnp.int32))
        c = end_list(c, nbrs, params)
        # Shepard filter with this (still valid) list at the end of each block
        if not cfg.consistent:  # (the consistent scheme's density diffusion takes its place)
            alive = (c.flags & status.UNSTABLE) == 0
            rho_f = shepard_density(c.state, c.tags, nbrs, params, cfg)
            c = c._replace(state=c.state._replace(rho=jnp.where(alive, rho_f, c.state.rho)))
        return c, last, perm

    block_fn = jax.checkpoint(block) if remat else block

    def first_rates(c: Carry, params):
        """The leapfrog's F^n at the chunk's start (one extra evaluation per chunk, so that the
        carry between chunks keeps its structure); None for the predictor-corrector."""
        if not leapfrog:
            return None
        nbrs = build(c, params)
        if stack is None:
            return compute_rates(c.state, c.tags, nbrs, params, cfg)
        return stack.rates(c.state, c.tags, nbrs, params)

    def chunk(c: Carry, params: Params, rebuild_every=None) -> Carry:
        every = cfg.rebuild_every if rebuild_every is None else rebuild_every
        every = jnp.asarray(every, jnp.int32)

        def body(cl, _):
            return block_fn(cl, params, every), None

        zero_i = jnp.zeros_like(c.steps)
        c = c._replace(
            elapsed=jnp.zeros_like(c.elapsed), steps=zero_i, max_count=zero_i, max_cell=zero_i
        )
        n = c.tags.active.shape[-1]
        if reorder:
            _check_reorderable(c.accum, n, 0 if stack is None else 1)
        perm = None
        if reorder:
            perm = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), c.tags.active.shape)
        (c, _, perm), _ = lax.scan(body, (c, first_rates(c, params), perm), None,
                                   length=n_blocks)
        if reorder:  # back to the original order: slot perm[i] gets particle i
            c = each(_unpermuted)(c, perm)
        return c

    return chunk


class BoundChunk(NamedTuple):
    """A compiled chunk program with its rebuild interval bound: call it like the chunk without
    the interval (`program` is the jitted function, shared by every interval)."""

    program: Any
    rebuild_every: Any

    def __call__(self, *args):
        return self.program(*args, self.rebuild_every)


def static_config(cfg: Config) -> Config:
    """cfg with the fields that are arguments of a compiled chunk, not part of it, set to one
    value (rebuild_every: `integrate.make_chunk`), for caching compiled programs."""
    return cfg.replace(rebuild_every=cfg.shepard_every)


def _each(stack):
    """fn itself for one scene, or vmapped over the members of a stacked batch."""
    return (lambda fn: fn) if stack is None else jax.vmap


def _unpermuted(c: Carry, perm) -> Carry:
    n = perm.shape[0]
    return _permuted(c, jnp.zeros_like(perm).at[perm].set(jnp.arange(n, dtype=jnp.int32)))


def _take(tree, order):
    """Every array of a pytree of per-particle arrays (leading axis N), reordered."""
    return jax.tree.map(lambda a: a[order], tree)


def _permuted(c: Carry, order) -> Carry:
    """The carry with its particles reordered: slot i gets particle order[i]."""
    return c._replace(state=_take(c.state, order), tags=_take(c.tags, order),
                      placed=c.placed[order])


def _check_reorderable(accum, n: int, axis: int = 0):
    """Config.reorder permutes the particles within a chunk; an observer that keeps an array per
    particle (its slot axis `axis`) would see its slots change meaning."""
    for leaf in jax.tree.leaves(accum):
        if getattr(leaf, "shape", ())[axis:axis + 1] == (n,):
            raise ValueError(
                "this observer keeps an array per particle, which Config.reorder (the cell"
                " ordering inside a chunk) would scramble; run with reorder=False")


def init_carry(state: State, tags: Tags, params: Params, t_left, observer=None):
    """The carry of a single scene at the start of a run (vmap it for a batch)."""
    dtype = state.rho.dtype
    zero_i = jnp.zeros((), jnp.int32)
    return Carry(
        state=state,
        tags=tags,
        placed=jnp.zeros(tags.active.shape, bool),
        t_left=jnp.asarray(t_left, dtype),
        elapsed=jnp.zeros((), dtype),
        flags=zero_i,
        steps=zero_i,
        fail_elapsed=jnp.full((), -1.0, dtype),
        max_count=zero_i,
        max_cell=zero_i,
        accum=None if observer is None else observer.init(state, tags, params),
    )
