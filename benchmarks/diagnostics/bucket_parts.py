"""Where a calibration bucket's step goes, and what joining its members into one particle
system would gain: the cheapest experiment that can refute stacking the calibration's members
(`calibration.ensemble`) before any of it is built.

Each bucket of the twelve tests at the calibration's settings (d_p = 4 mm unless --dp,
`calibration.ensemble.DEFAULT_SETTINGS`: 10 columns, 3 members a test, three buckets) is run for
one 30-step leapfrog chunk (`lax.map` over members, as the CPU runs it); from that state, in the
chunk's own slot order (each member's bed first, then cell order), are timed:

- step: a whole step of the chunk (map);
- build: one neighbour-list build of every member (`ghosts.build`, map), and its share of a
  step at the chunk's rebuild interval;
- rates map: `compute_rates` of every member in `lax.map`, as a step makes it (one evaluation a
  leapfrog step);
- rates vmap: the same, vmapped;
- rates joined: the members' particles and surface ghosts joined into one system of M N slots
  (the members' bed slots first, in one head; the lists' indices moved to the joined slots), one
  `compute_rates` call. Pairs stay within their member because the lists do. Every member gets
  member 0's Params here (per-particle parameters are not built: the experiment times the pair
  work), so the check is that joined and map give the same rates with those Params.

A rate evaluation and a build are timed `--repeat` times inside one program, each depending on
the last (positions and velocities moved by zero times its result, which XLA does not fold), so
that no part is hoisted out of the loop and the call's own overhead is not counted; the forms
are interleaved over `--rounds` rounds. "joined step" is step - rates map + rates joined: a
step with its rates joined and everything else as today, the most that joining the rates alone
could give.

Run by hand, from the repository:

    python benchmarks/diagnostics/bucket_parts.py
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from batch_throughput import calibration_buckets, warm_bucket  # noqa: E402
from step_throughput import machine  # noqa: E402

from jaxsph import ghosts, neighbors  # noqa: E402
from jaxsph.neighbors import NeighborList  # noqa: E402
from jaxsph.physics.rates import compute_rates  # noqa: E402
from jaxsph.state import BED, State, Tags  # noqa: E402


def joined(state, tags, nbrs, bed_slots):
    """The members [M, N] as one system, slot order (each member's first bed_slots slots, all
    members), then (each member's other slots), then the ghosts [M G]; returns the joined state,
    tags, list and `order`, the joined slot of each member's slot [M, N]."""
    m, n = tags.kind.shape
    g = nbrs.ghost_src.shape[1]
    b = bed_slots
    mi = np.arange(m)[:, None]
    si = np.arange(n)[None, :]
    order = np.where(si < b, mi * b + si, m * b + mi * (n - b) + (si - b))  # [M, N]
    inv = np.empty(m * n, np.int64)
    inv[order.ravel()] = np.arange(m * n)
    # a member's neighbour index j (over its N + G slots, sentinel N + G) -> a joined index
    lookup = np.concatenate([order, m * n + mi * g + np.arange(g)[None, :],
                             np.full((m, 1), m * (n + g))], axis=1)  # [M, N + G + 1]

    def flat(a):  # [M, N, ...] -> [M N, ...] in joined order
        a = a.reshape((m * n,) + a.shape[2:])
        return a[inv]

    idx = np.asarray(nbrs.idx)  # [M, K, N]
    idx_j = np.take_along_axis(lookup[:, None, :], idx, axis=2)  # [M, K, N]
    idx_j = np.transpose(idx_j, (1, 0, 2)).reshape(idx.shape[1], m * n)[:, inv]
    src = np.asarray(nbrs.ghost_src)
    src_j = np.take_along_axis(order, src, axis=1).ravel()
    ref = np.asarray(nbrs.ref_pos)
    ref_j = np.concatenate([ref[:, :n].reshape(m * n, 2)[inv], ref[:, n:].reshape(m * g, 2)])
    st = State(*(jnp.asarray(flat(np.asarray(a))) for a in state))
    tg = Tags(*(jnp.asarray(flat(np.asarray(a))) for a in tags))
    nb = NeighborList(idx=jnp.asarray(idx_j, jnp.int32), ref_pos=jnp.asarray(ref_j),
                      flags=nbrs.flags[0], max_count=nbrs.max_count[0],
                      max_cell=nbrs.max_cell[0], ghost_src=jnp.asarray(src_j, jnp.int32),
                      ghost_active=jnp.asarray(np.asarray(nbrs.ghost_active).ravel()))
    return st, tg, nb, order


def p0_of(params):
    return jax.tree.map(lambda a: a[0], params)


def in_cell_order(state, tags, params, cfg):
    """Each member's particles as a chunk holds them (`integrate.make_chunk` with reorder and
    the extrapolated bed): the bed first, each group in cell order; the chunk's carry comes
    back in its original slot order, where the bed's passes would fall back to every slot."""
    def one(s, t):
        bed = (t.kind == BED) & t.active
        order = neighbors.cell_order(s.pos, t.active, params.length, cfg, bed)
        return jax.tree.map(lambda a: a[order], s), jax.tree.map(lambda a: a[order], t)

    return jax.vmap(one)(state, tags)


def repeated(fn, k):
    """jit of k evaluations of fn(state, ...) -> acc in one program, each one's positions and
    velocities depending on the last one's acceleration (by a zero factor, which XLA does not
    fold), so that no part of an evaluation is hoisted out of the loop, shared or dropped: the
    time of an evaluation without the call's own overhead."""
    def body(_, c):
        state, acc = c[0], c[1]
        state = state._replace(pos=state.pos + 0.0 * acc, vel=state.vel + 0.0 * acc)
        return (state, fn(state, *c[2:])) + tuple(c[2:])

    def run(state, *rest):
        acc = jnp.zeros_like(state.vel)
        return jax.lax.fori_loop(0, k, body, (state, acc) + rest)[1]

    return jax.jit(run)


def repeated_build(cfg, params, k):
    """jit of k list builds of every member (`lax.map`), each from positions moved by zero times
    the last one's indices (as `repeated`)."""
    def body(_, c):
        state, tags, x = c
        state = state._replace(pos=state.pos + 0.0 * x[:, None, None])
        nb = jax.lax.map(lambda a: ghosts.build(a[0].pos, a[1], params, cfg), (state, tags))
        return state, tags, jnp.sum(nb.idx, axis=(1, 2)).astype(state.pos.dtype)

    def run(state, tags):
        x = jnp.zeros(tags.kind.shape[0], state.pos.dtype)
        return jax.lax.fori_loop(0, k, body, (state, tags, x))[2]

    return jax.jit(run)


def timed(fn, *args):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


def measure(batch, args):
    """One bucket's row of the table (`main`)."""
    f_step, warm, cfg, _ = warm_bucket(batch, "map")
    p0 = p0_of(batch.params)
    state, tags = in_cell_order(warm.state, warm.tags, p0, cfg)
    m = batch.size
    params = jax.tree.map(lambda a: jnp.broadcast_to(a, (m,) + a.shape), p0)
    nbrs = jax.vmap(lambda p, t: ghosts.build(p, t, p0, cfg))(state.pos, tags)
    one = lambda s, t, nb, p: compute_rates(s, t, nb, p, cfg, cfg.bed_slots).acc  # noqa: E731
    f_map = repeated(lambda s, t, nb, p: jax.lax.map(lambda x: one(*x), (s, t, nb, p)),
                     args.repeat)
    f_vmap = repeated(jax.vmap(one), args.repeat)
    st, tg, nb, order = joined(state, tags, nbrs, cfg.bed_slots)
    cfg_j = cfg.replace(capacity=m * cfg.capacity, ghost_capacity=m * cfg.ghost_capacity,
                        bed_slots=m * cfg.bed_slots)
    f_flat = repeated(lambda s, t, nb: compute_rates(s, t, nb, p0, cfg_j,
                                                     cfg_j.bed_slots).acc, args.repeat)
    a_map = np.asarray(f_map(state, tags, nbrs, params))
    a_flat = np.asarray(f_flat(st, tg, nb))[order]
    active = np.asarray(tags.active)
    diff = float(np.max(np.abs(a_flat - a_map)[active]))
    scale = float(np.max(np.abs(a_map)[active]))
    f_vmap(state, tags, nbrs, params)
    f_build = repeated_build(cfg, p0, args.repeat)
    f_build(state, tags)
    t = {"step": [], "build": [], "map": [], "vmap": [], "joined": []}
    for _ in range(args.rounds):
        t["step"].append(timed(f_step, warm, batch.params) / cfg.shepard_every)
        t["build"].append(timed(f_build, state, tags) / args.repeat)
        t["map"].append(timed(f_map, state, tags, nbrs, params) / args.repeat)
        t["vmap"].append(timed(f_vmap, state, tags, nbrs, params) / args.repeat)
        t["joined"].append(timed(f_flat, st, tg, nb) / args.repeat)
    med = {k: 1e3 * np.median(v) for k, v in t.items()}
    ratio = {k: np.median(np.array(t["map"]) / np.array(t[k])) for k in ("vmap", "joined")}
    step_j = med["step"] - med["map"] + med["joined"]
    return (m, cfg.capacity, cfg.rebuild_every, med, ratio, step_j, diff, scale)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=10, help="evaluations per timed call")
    args = ap.parse_args(argv)
    print(machine())
    settings, batches = calibration_buckets(args.dp)
    print(f"\nd_p = {args.dp} m, {settings.columns} columns, {settings.members} members per test;"
          f" medians of {args.rounds} interleaved rounds")
    rows = [(i,) + measure(batch, args) for i, batch in enumerate(batches)]
    print("\nms per step, per build, per rate evaluation; speeds against map")
    print("bucket members slots | step | build every  share | rates map  share | vmap (speed)"
          " | joined (speed) | joined step (speed) | max |a_joined - a_map|")
    for i, m, cap, every, med, ratio, step_j, diff, scale in rows:
        print(f"{i:6d} {m:7d} {cap:5d} | {med['step']:.2f} | {med['build']:.2f} {every:5d}"
              f" {100 * med['build'] / every / med['step']:5.0f} % | {med['map']:.2f}"
              f" {100 * med['map'] / med['step']:6.0f} % | {med['vmap']:.2f} ({ratio['vmap']:.2f}x)"
              f" | {med['joined']:.2f} ({ratio['joined']:.2f}x) | {step_j:.2f}"
              f" ({med['step'] / step_j:.2f}x) | {diff:.1e} of {scale:.1e} m/s^2")
    total = sum(r[4]["step"] for r in rows) / sum(r[6] for r in rows)
    print(f"all buckets: a step with the rates joined {total:.2f}x as fast (the rest as today)")

if __name__ == "__main__":
    main()
