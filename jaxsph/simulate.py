"""The host loop: compiled chunks of steps, capacity regrowth with reruns, progress, failures.

    result = simulate(scene, duration=1.0)                      # one scene
    result = simulate(batch, duration=1.0)                      # a vmapped batch (see batch.py)

Between chunks the host checks the status flags. A capacity flag (cell or neighbour overflow, a
particle outrunning the skin) means the chunk's results are invalid: the host grows the capacity
(or rebuilds the list more often), recompiles, and reruns the chunk from its start, so nothing
computed before is lost. Instability flags stop that scene at its last good state; `check_stable`
turns them into an error that says at which step and time and why.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

from jaxsph import distributed, sharding, status, tangents
from jaxsph.batch import member_mapping, over_members, stackable
from jaxsph.integrate import BoundChunk, Carry, Observer, init_carry, make_chunk, static_config
from jaxsph.stacked import Stacked, check_shared_length
from jaxsph.state import Config, Params, State, Tags


class UnstableRunError(RuntimeError):
    """Raised by `check_stable` when a scene blew up; carries the step, time and cause."""

    def __init__(self, message, *, step, time, flags):
        super().__init__(message)
        self.step, self.time, self.flags = step, time, flags


class CapacityRunawayError(RuntimeError):
    """Raised when regrowing the capacities does not stop the overflows: particles that keep
    clumping, which in practice means the run has gone unstable."""


class Result(NamedTuple):
    """Outcome of `simulate` (arrays have a leading batch axis for a batch)."""

    state: State
    tags: Tags  # final kinds and active mask
    time: np.ndarray  # simulated time reached [s], float64
    steps: np.ndarray  # steps taken
    flags: np.ndarray  # status bits (0 = ok)
    fail_time: np.ndarray  # time at which the scene became unstable (nan if it did not)
    fail_step: np.ndarray  # step at which it became unstable (-1 if it did not)
    accum: Any  # diagnostics accumulator
    cfg: Config  # the configuration finally used (capacities may have grown)
    wall: float  # wall-clock seconds, compilation included
    regrowths: int  # how many chunks were rerun with more capacity
    tangent: Any = None  # jaxsph.tangents.Tangent of a run with tangent=..., else None


def compiled_chunk(cfg: Config, n_blocks: int, observer, batched: bool, boundary=None,
                   mode: str | None = None):
    """The jitted (and, for a batch, mapped over its members: `batch.over_members`, with
    `mode`) chunk(carry, params) at cfg.rebuild_every. Configurations that differ only in
    rebuild_every share one compiled program: the interval is the chunk's argument."""
    mode = (mode or member_mapping()) if batched else None  # (resolved before the cache)
    program = _compiled_chunk(static_config(cfg), n_blocks, observer, batched, boundary, mode)
    return BoundChunk(program, np.int32(cfg.rebuild_every))


@functools.lru_cache(maxsize=64)
def _compiled_chunk(cfg: Config, n_blocks: int, observer, batched: bool, boundary, mode):
    if batched and stackable(cfg, boundary, mode):
        return jax.jit(make_chunk(cfg, n_blocks, observer, boundary, stack=Stacked(cfg)))
    fn = make_chunk(cfg, n_blocks, observer, boundary)
    if batched:
        fn = over_members(fn, in_axes=(0, 0, None), mode=mode)
    return jax.jit(fn, donate_argnums=())


def grow(cfg: Config, carry: Carry, flags: int) -> Config:
    """A configuration with room for what overflowed (the host's response to capacity flags)."""
    changes = {}
    if flags & status.CELL_OVERFLOW:
        need = int(np.max(np.asarray(carry.max_cell)))
        changes["cell_capacity"] = max(need + 2, cfg.cell_capacity + 2)
    if flags & status.NEIGHBOR_OVERFLOW and not flags & status.CELL_OVERFLOW:
        # (after a cell overflow the counts come from truncated cells: grow the cells first)
        need = int(np.max(np.asarray(carry.max_count)))
        changes["max_neighbors"] = max(need + 4, cfg.max_neighbors + 4)
    if flags & status.SKIN_EXCEEDED:
        divisors = [d for d in range(1, cfg.rebuild_every) if cfg.shepard_every % d == 0]
        if divisors:
            changes["rebuild_every"] = divisors[-1]
        else:
            changes["skin"] = cfg.skin * 1.5
    if flags & status.BUFFER_EXHAUSTED:  # more slots: the host pads the carry to match
        changes["capacity"] = cfg.capacity + max(16, cfg.capacity // 8)
    if flags & status.GHOST_OVERFLOW:
        changes["ghost_capacity"] = cfg.ghost_capacity + max(16, cfg.ghost_capacity // 4)
    if flags & status.PROBE_OVERFLOW:
        raise RuntimeError("the inlet probes' pre-selection overflowed; rebuild the open channel "
                           "with a larger probe capacity")
    return cfg.replace(**changes)


def pad_slots(carry: Carry, old: int, new: int, batched: bool) -> Carry:
    """The carry with `new - old` inactive slots appended (after a BUFFER_EXHAUSTED regrowth).

    Every per-slot array (its slot axis has length `old`: axis 0, or 1 in a batch) is padded:
    positions and velocities with zeros, densities with rho0, kinds with OUTFLOW and the active
    mask with False; an observer's per-slot arrays alike.
    """
    from jaxsph.state import OUTFLOW, RHO0

    axis = 1 if batched else 0

    def pad(a, fill=None):
        if not hasattr(a, "ndim") or a.ndim <= axis or a.shape[axis] != old:
            return a
        widths = [(0, 0)] * a.ndim
        widths[axis] = (0, new - old)
        if fill is None:
            fill = False if a.dtype == bool else (OUTFLOW if a.dtype.kind == "i" else 0)
        return jax.numpy.pad(a, widths, constant_values=fill)

    state = carry.state
    state = state._replace(pos=pad(state.pos, 0.0), vel=pad(state.vel, 0.0),
                           rho=pad(state.rho, RHO0))
    return carry._replace(state=state, tags=jax.tree.map(pad, carry.tags),
                          placed=pad(carry.placed, False), accum=jax.tree.map(pad, carry.accum))


def simulate(
    scene,
    *,
    duration: float,
    observer: Observer | None = None,
    blocks_per_chunk: int = 4,
    callback: Callable[[dict], None] | None = None,
    max_regrowths: int = 8,
    carry: Carry | None = None,
    time_offset=0.0,
    t_end=None,
    boundary=None,
    shard: bool | None = None,
    tangent=None,
    tangent_carry=None,
    time_step: str = "frozen",
    positions: str = "followed",
    relax_time: float | None = None,
    mapping: str | None = None,
) -> Result:
    """Advances a scene (or a batch) by `duration` seconds of simulated time.

    Args:
      scene: a `Scene` or `Batch` (anything with state, tags, params, cfg; batched if params.rd
        has a batch axis).
      duration: simulated time to run [s].
      observer: diagnostics accumulated inside the loop.
      blocks_per_chunk: chunk length in units of shepard_every steps (host checks between chunks).
      callback: called after each accepted chunk with a dict (time, steps, wall, flags, carry).
      max_regrowths: give up after this many capacity regrowths.
      carry: resume from this carry (e.g. a checkpoint) instead of the scene's initial state.
      time_offset: simulated time already run before `carry` (float or per-scene array) [s].
      boundary: open-boundary hook (None: the scene's own, if it has one, else periodic ends).
      shard: split a batch over all visible devices (None: whenever there are several; see
        sharding.py). The results are the same as on one device.
      t_end: absolute end time (overrides time_offset + duration; a resumed run passes the
        original end time so that its chunks see exactly the same time left as an uninterrupted
        run, and give the same result).
      tangent: `jaxsph.tangents.Directions`: also carry the forward-mode derivative of the run
        along these directions (`jaxsph.tangents`); the Result's `tangent` holds it, and the
        callback's dict has it as "tangent".
      tangent_carry: resume the tangent from this `Tangent` (with `carry`, from a checkpoint).
      time_step: "frozen" (the CFL step passes no derivative) or "traced" (`jaxsph.tangents`).
      positions: "followed" (the exact tangent), "frozen" (the particles' displacements pass
        no derivative), "vertical" (their streamwise part passes none) or "relaxed" (followed
        within each chunk, the positions' tangent relaxed towards the scene's between chunks:
        `jaxsph.tangents.relax`; keep the chunks short against relax_time).
      relax_time: the relaxed tangent's time scale [s] (None: `tangents.RELAX_TIME`).
      mapping: how a batch's members are run on one device: "map", "vmap" or "stacked"
        (`batch.member_mapping`; None: its default). A batch sharded over several devices is
        vmapped.
    """
    if duration <= 0:
        raise ValueError(f"duration = {duration} s must be positive")
    cfg: Config = scene.cfg
    tags: Tags = scene.tags
    params: Params = scene.params
    batched = np.ndim(params.rd) > 0
    boundary = boundary if boundary is not None else getattr(scene, "boundary", None)
    start = time.perf_counter()
    if carry is None:
        init = functools.partial(init_carry, observer=observer)
        carry = (jax.vmap(init, in_axes=(0, 0, 0, None)) if batched else init)(
            scene.state, tags, params, duration
        )
    size = int(np.shape(params.rd)[0]) if batched else 1
    if batched and stackable(cfg, boundary, mapping):
        check_shared_length(params)
    tan, dparams = None, None
    if tangent is not None:
        tangents.check_options(time_step, positions)
        tan = tangent_carry if tangent_carry is not None else tangents.start(carry, tangent,
                                                                              batched)
        dparams = tangent.params
    relaxing = tan is not None and positions == "relaxed"
    pos_scene = tangent.state.pos if relaxing else None  # what the relaxed tangent relaxes to
    relax_time = tangents.RELAX_TIME if relax_time is None else float(relax_time)
    if relaxing and not relax_time > 0:
        raise ValueError(f"relax_time = {relax_time} s must be positive")
    if relaxing and pos_scene.shape[-2] < tan.state.pos.shape[-2]:  # (resumed after a regrowth)
        pos_scene = tangents.pad_tangent(pos_scene, pos_scene.shape[-2], tan.state.pos.shape[-2],
                                         batched)
    mesh = sharding.batch_mesh(shard) if batched else None
    # several processes: each runs its own slice of the members, gathered after every chunk
    # (jaxsph/distributed.py), so that this loop sees the whole batch on every process
    split = distributed.Split.of(size) if batched else None
    target = size if split is not None else sharding.padded_size(size, mesh)
    if split is not None:
        # (every process must split the same batch from the same times: a resumed run whose
        # checkpoint one process lacks would otherwise exchange mismatched slices)
        distributed.check_same("batches or times", size, repr(cfg), time_offset, t_end,
                               duration)
        run_chunk = _split_program(split, mesh, params, dparams)
    elif mesh is not None:
        carry = sharding.shard(sharding.pad_batch(carry, size, target), mesh)
        params = sharding.shard(sharding.pad_batch(params, size, target), mesh)
        if tan is not None:
            tan = sharding.shard(sharding.pad_batch(tan, size, target), mesh)
            dparams = sharding.shard(sharding.pad_batch(dparams, size, target), mesh)
            if relaxing:
                pos_scene = sharding.shard(sharding.pad_batch(pos_scene, size, target), mesh)
        time_offset = np.broadcast_to(np.asarray(time_offset, float), (size,))
        time_offset = np.concatenate([time_offset, np.repeat(time_offset[:1], target - size)])
        if t_end is not None:
            t_end = np.broadcast_to(np.asarray(t_end, float), (size,))
            t_end = np.concatenate([t_end, np.repeat(t_end[:1], target - size)])
    shape = np.shape(params.rd)
    t_now = np.broadcast_to(np.asarray(time_offset, np.float64), shape).copy()
    t_end = t_now + duration if t_end is None else np.broadcast_to(np.asarray(t_end, float), shape)
    steps = np.zeros(shape, np.int64)
    flags_all = np.zeros(shape, np.int64)
    fail_time = np.full(shape, np.nan)
    fail_step = np.full(shape, -1, np.int64)
    regrowths = 0
    # rebuild_every comes back up once the particles move slowly again (a disordered start
    # relaxes by shifting within the first second or so, and would otherwise leave the list
    # rebuilt every step for the rest of the run): after `wait` clean chunks the next larger
    # divisor is tried; a chunk that then exceeds the skin is rerun at the old interval (not
    # counted as a regrowth) and the wait doubles
    base_rebuild, clean, wait, before_try = cfg.rebuild_every, 0, 4, None
    while True:
        running = (t_end - t_now > 1e-12 * np.maximum(1.0, t_end)) & (
            (flags_all & status.UNSTABLE) == 0
        )
        if not running.any():
            break
        t_left = np.where(running, t_end - t_now, 0.0)
        carry = carry._replace(t_left=jax.numpy.asarray(t_left, carry.t_left.dtype))
        # a batch sharded over several devices is vectorised, so that its member axis can be
        # partitioned (a lax.map over members would run them one after the other)
        mode = "vmap" if mesh is not None else mapping
        if tan is None:
            program = compiled_chunk(cfg, blocks_per_chunk, observer, batched, boundary, mode)
        else:
            program = tangents.compiled_tangent_chunk(
                cfg, blocks_per_chunk, observer, batched, boundary, mode, time_step, positions)
        if split is not None:
            new, new_tan = run_chunk(program, carry, tan)
        elif tan is None:
            new = program(carry, params)
        else:
            new, new_tan = program(carry, tan, params, dparams)
        flags = np.asarray(new.flags)
        cap = int(np.bitwise_or.reduce(flags.ravel() & status.CAPACITY)) if flags.size else 0
        if cap and before_try is not None and cap == status.SKIN_EXCEEDED:
            cfg, before_try, clean, wait = before_try, None, 0, 2 * wait
            continue  # rerun the chunk at the interval that worked
        before_try = None
        if cap:
            regrowths += 1
            if regrowths > max_regrowths:
                raise CapacityRunawayError(f"capacity still short after {max_regrowths} regrowths: "
                                   f"{status.describe(cap)}. Particles that keep clumping "
                                   "usually mean the run is unstable: try a smaller --cfl or a "
                                   "larger --sound-speed")
            grown = grow(cfg, new, cap)
            if grown.capacity != cfg.capacity:  # more slots: pad the chunk's start to match
                carry = pad_slots(carry, cfg.capacity, grown.capacity, batched)
                if tan is not None:
                    tan = tangents.pad_tangent(tan, cfg.capacity, grown.capacity, batched)
                if relaxing:
                    pos_scene = tangents.pad_tangent(pos_scene, cfg.capacity, grown.capacity,
                                                     batched)
            cfg = grown
            continue  # rerun the same chunk from its start with the larger configuration
        elapsed = np.asarray(new.elapsed, np.float64)
        new_fail = ((flags & status.UNSTABLE) != 0) & ((flags_all & status.UNSTABLE) == 0)
        fe = np.asarray(new.fail_elapsed, np.float64)
        fail_time = np.where(new_fail, t_now + np.maximum(fe, 0.0), fail_time)
        stp = np.asarray(new.steps)
        fail_step = np.where(new_fail, steps + stp, fail_step)
        steps += stp
        t_now = t_now + elapsed
        flags_all |= flags
        carry = new
        if tan is not None:
            tan = new_tan
            if relaxing:
                tan = tangents.relax(tan, pos_scene, elapsed, relax_time)
        clean += 1
        if cfg.rebuild_every < base_rebuild and clean >= wait:
            larger = [d for d in range(cfg.rebuild_every + 1, base_rebuild + 1)
                      if cfg.shepard_every % d == 0]
            before_try, clean = cfg, 0
            cfg = cfg.replace(rebuild_every=larger[0])
        if callback is not None:
            cut = (lambda a: a[:size]) if batched else (lambda a: a)  # noqa: E731
            callback({"time": cut(t_now.copy()), "steps": cut(steps.copy()),
                      "flags": cut(flags_all.copy()), "wall": time.perf_counter() - start,
                      "carry": sharding.unpad_batch(carry, size) if batched else carry,
                      "cfg": cfg,
                      "tangent": (sharding.unpad_batch(tan, size) if batched and tan is not None
                                  else tan)})
    jax.block_until_ready(carry.state)
    if batched and target != size:
        carry = sharding.unpad_batch(carry, size)
        if tan is not None:
            tan = sharding.unpad_batch(tan, size)
        t_now, steps, flags_all = t_now[:size], steps[:size], flags_all[:size]
        fail_time, fail_step = fail_time[:size], fail_step[:size]
    return Result(state=carry.state, tags=carry.tags, time=t_now, steps=steps, flags=flags_all,
                  fail_time=fail_time, fail_step=fail_step, accum=carry.accum, cfg=cfg,
                  wall=time.perf_counter() - start, regrowths=regrowths, tangent=tan)


def _split_program(split, mesh, params, dparams):
    """run(program, carry, tangent) -> (new carry, new tangent): one chunk of this process's
    slice of the members (`distributed.Split`; over its own devices where `mesh`), gathered
    into the whole batch again. The parameters' slices are taken once."""
    per = split.per
    target = sharding.padded_size(per, mesh)

    def place(tree):
        tree = split.local(tree)
        if mesh is not None:
            tree = sharding.shard(sharding.pad_batch(tree, per, target), mesh)
        return tree

    local_params = place(params)
    local_dparams = None if dparams is None else place(dparams)

    def run(program, carry, tan):
        if tan is None:
            return split.gather(program(place(carry), local_params)), None
        return split.gather(program(place(carry), place(tan), local_params, local_dparams))

    return run


def check_stable(result: Result) -> Result:
    """Raises UnstableRunError naming the step, time and cause if any scene became unstable."""
    flags = np.atleast_1d(result.flags)
    bad = np.flatnonzero(flags & status.UNSTABLE)
    if bad.size:
        i = int(bad[0])
        step = int(np.atleast_1d(result.fail_step)[i])
        t = float(np.atleast_1d(result.fail_time)[i])
        which = f"scene {i} of the batch" if np.ndim(result.flags) else "the run"
        raise UnstableRunError(
            f"{which} became unstable at step {step}, t = {t:.6g} s: "
            f"{status.describe(int(flags[i]) & status.UNSTABLE)}. Try a smaller --cfl or a larger "
            "--sound-speed.",
            step=step, time=t, flags=int(flags[i]),
        )
    return result
