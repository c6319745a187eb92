"""Batched throughput of the 2D calibration workload: the twelve flume tests x several R_d x
ensemble members in one compiled run, member-steps per second and the padding waste.

Run by hand (not part of the test suite):

    python benchmarks/batch_throughput.py                      # 12 tests x 4 R_d x 3 members, 4 mm
    python benchmarks/batch_throughput.py --rd-count 1 --members 1 --modes vmap map

Each member is one periodic channel (L = 2 H, the consistent scheme, leapfrog C = 1, mixing
length + drag, from the lattice column's profile; the members of one R_d differ by an initial
position noise of 0.01 d_p, as issue 14's ensembles do). The tests are sorted by particle count
and split into `--buckets` batches of similar size, each padded to its largest member: the
padding waste (empty slots over all slots) is reported per bucket and in all. A batch runs as
`jax.vmap` over its members (mode "vmap") or as `lax.map`, one member after the other inside
one compiled chunk (mode "map"), side by side (`jaxsph.batch.over_members`; `jaxsph.simulate`
uses "map" on the CPU and "vmap" elsewhere). Measured once with vectorised groups of 15
members inside a `lax.map` (`lax.map(batch_size=15)`): 37.5 ms a step of the first bucket
against 18.5 one member at a time and 59 all vectorised; not kept. Compilation is excluded:
each bucket is compiled and run once, then timed over `--chunks` chunks of 30 steps, median of
`--repeats`.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import step_throughput as st

from jaxsph.batch import over_members, stack
from jaxsph.cases import SPHERE_DIAMETER, flume_cases
from jaxsph.integrate import init_carry, make_chunk
from jaxsph.runner import ChannelSpec, build_scenes


def member_scenes(specs, *, dp, rds, members, cfg_kw):
    """All members of the given tests: for each test, R_d and member, one scene."""
    out = []
    for spec in specs:
        base = build_scenes([spec], dp=dp, sphere_diameter=SPHERE_DIAMETER, init="column",
                            turbulence="mixing-length", cfg_kw=cfg_kw, dtype=None,
                            length_over_h=2.0)[0]
        for rd in rds:
            for k in range(members):
                rng = np.random.default_rng(1000 * k + 7)
                pos = np.asarray(base.state.pos).copy()
                fluid = np.asarray(base.tags.kind) == 0
                if k:  # member 0 is the lattice itself
                    pos[fluid] += 0.01 * dp * rng.uniform(-1, 1, (fluid.sum(), 2))
                out.append(dataclasses.replace(
                    base, state=base.state._replace(pos=jnp.asarray(pos, base.state.pos.dtype)),
                    params=base.params._replace(rd=jnp.asarray(rd, base.params.rd.dtype))))
    return out


def buckets_of(scenes, count):
    """Scenes sorted by particle count, split into `count` groups of consecutive sizes."""
    order = np.argsort([s.n_particles for s in scenes], kind="stable")
    return [[scenes[i] for i in part] for part in np.array_split(order, count) if len(part)]


def compiled(cfg, mode, blocks):
    return jax.jit(over_members(make_chunk(cfg, blocks), mode=mode))


def time_bucket(batch, mode, chunks, repeats):
    init = jax.vmap(init_carry, in_axes=(0, 0, 0, None))
    carry0 = init(batch.state, batch.tags, batch.params, 1e6)
    fn, warm, cfg, compile_s = st.clean_warm_chunk(
        batch.cfg, 1, carry0, batch.params, compile=lambda cfg: compiled(cfg, mode, 1))
    times = []
    for _ in range(repeats):
        carry = warm
        t0 = time.perf_counter()
        for _ in range(chunks):
            carry = fn(carry, batch.params)
        jax.block_until_ready(carry.state)
        times.append(time.perf_counter() - t0)
    steps = chunks * cfg.shepard_every
    return float(np.median(times)) / steps, compile_s, cfg


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--tests", nargs="*", default=None, help="test ids (default: all twelve)")
    ap.add_argument("--rd-count", type=int, default=4, help="R_d values per test")
    ap.add_argument("--members", type=int, default=3, help="ensemble members per R_d")
    ap.add_argument("--buckets", type=int, default=3, help="batches of similar size")
    ap.add_argument("--modes", nargs="+", default=["vmap", "map"], choices=("vmap", "map"))
    ap.add_argument("--chunks", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    ids = args.tests or [c.test_id for c in flume_cases()]
    specs = [ChannelSpec.from_case(t) for t in ids]
    cfg_kw = dict(integrator="leapfrog", cfl=1.0, max_neighbors=28, cell_capacity=24)
    rds = np.linspace(0.5, 1.5, args.rd_count) if args.rd_count > 1 else [1.0]
    scenes = []
    for spec in specs:  # R_d from 0.5 to 1.5 times the default d_s / 2
        scenes += member_scenes([spec], dp=args.dp, rds=[r * spec.rd for r in rds],
                                members=args.members, cfg_kw=cfg_kw)
    print(f"backend {jax.default_backend()}, {jax.devices()[0].device_kind}; d_p = {args.dp} m,"
          f" {len(ids)} tests x {args.rd_count} R_d x {args.members} members = {len(scenes)}")
    total = {m: 0.0 for m in args.modes}
    slots_all = active_all = 0
    for i, group in enumerate(buckets_of(scenes, args.buckets)):
        batch = stack(group)
        active = int(np.sum(np.asarray(batch.tags.active)))
        slots = batch.cfg.capacity * batch.size
        slots_all, active_all = slots_all + slots, active_all + active
        line = (f"bucket {i}: {batch.size:3d} members, {min(s.n_particles for s in group)}-"
                f"{batch.cfg.capacity} particles, padding {1 - active / slots:5.1%}")
        for mode in args.modes:
            per_step, compile_s, cfg = time_bucket(batch, mode, args.chunks, args.repeats)
            total[mode] += per_step
            line += (f" | {mode}: {per_step * 1e3:8.1f} ms/step, {batch.size / per_step:8.1f}"
                     f" member-steps/s, {active / per_step:.3e} particle-steps/s (compile"
                     f" {compile_s:.0f} s, rebuild every {cfg.rebuild_every})")
        print(line, flush=True)
    print(f"padding waste over all buckets: {1 - active_all / slots_all:.1%}")
    for mode, sec in total.items():
        print(f"{mode}: one step of all {len(scenes)} members {sec * 1e3:.1f} ms ->"
              f" {len(scenes) / sec:.1f} member-steps/s, {active_all / sec:.3e} particle-steps/s")


if __name__ == "__main__":
    main()
