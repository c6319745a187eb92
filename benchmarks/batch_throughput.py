"""Batched throughput of the 2D calibration workload: the twelve flume tests x several R_d x
ensemble members in one compiled run, member-steps per second and the padding waste.

Run by hand (not part of the test suite):

    python benchmarks/batch_throughput.py                      # 12 tests x 4 R_d x 3 members, 4 mm
    python benchmarks/batch_throughput.py --rd-count 1 --members 1 --modes vmap map
    python benchmarks/batch_throughput.py --rd-count 1 --members 3 --columns 10 --modes map --flat

Each member is one periodic channel built by the 2D calibration's own ensemble code
(`calibration.ensemble`: the consistent scheme, leapfrog C = 1, mixing length + drag, from the
lattice column's profile, members differing by an initial displacement of 0.01 d_p; L = 2 H, or
`--columns N` particle columns as the calibration's default of 10). The channels are sorted by
particle count and cut into `--buckets` batches of consecutive sizes with the least padding
(`ensemble.best_cuts`), each padded to its largest member: the padding waste (empty slots over
all slots) is reported per bucket and in all. A batch runs as
`jax.vmap` over its members (mode "vmap") or as `lax.map`, one member after the other inside
one compiled chunk (mode "map"), side by side (`jaxsph.batch.over_members`; `jaxsph.simulate`
uses "map" on the CPU and "vmap" elsewhere). Measured once with vectorised groups of 15
members inside a `lax.map` (`lax.map(batch_size=15)`): 37.5 ms a step of the first bucket
against 18.5 one member at a time and 59 all vectorised; not kept. Compilation is excluded:
each bucket is compiled and run once, then timed over `--chunks` chunks of 30 steps, median of
`--repeats`. With `--flat`, one channel holding as many particles as all members together is
timed beside them: the bound on what running the members as one system could gain.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np
import step_throughput as st

from calibration.ensemble import (
    DEFAULT_SETTINGS,
    EnsembleSettings,
    best_cuts,
    bucket_batch,
    channel_particles,
)
from jaxsph.batch import over_members
from jaxsph.cases import SPHERE_DIAMETER, flume_cases
from jaxsph.integrate import init_carry, make_chunk
from jaxsph.runner import ChannelSpec


def compiled(cfg, mode, blocks):
    return jax.jit(over_members(make_chunk(cfg, blocks), mode=mode))


def warm_bucket(batch, mode="map"):
    """A batch's one-block chunk compiled for `mode` and run clean once from its start
    (`step_throughput.clean_warm_chunk`): (fn, warm carry, cfg, seconds of the last attempt)."""
    carry0 = jax.vmap(init_carry, in_axes=(0, 0, 0, None))(batch.state, batch.tags,
                                                          batch.params, 1e6)
    return st.clean_warm_chunk(batch.cfg, 1, carry0, batch.params,
                               compile=lambda cfg: compiled(cfg, mode, 1))


def calibration_buckets(dp=0.004):
    """(settings, batches): the twelve tests' buckets as the calibration cuts them,
    `calibration.ensemble.DEFAULT_SETTINGS` at d_p."""
    specs = [ChannelSpec.from_case(c.test_id) for c in flume_cases()]
    settings = dataclasses.replace(DEFAULT_SETTINGS, dp=dp)
    sizes = [channel_particles(sp, settings) for sp in specs]
    return settings, [bucket_batch(group, specs, settings, SPHERE_DIAMETER)
                      for group in best_cuts(sizes, settings.buckets)]


def time_bucket(batch, mode, chunks, repeats):
    fn, warm, cfg, compile_s = warm_bucket(batch, mode)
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
    ap.add_argument("--columns", type=int, default=None,
                    help="channel length in particle columns (default: L = 2 H)")
    ap.add_argument("--flat", action="store_true",
                    help="also time one channel holding as many particles as all members"
                         " together (the deepest test, lengthened): what running the members"
                         " as one system would approach")
    ap.add_argument("--chunks", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    ids = args.tests or [c.test_id for c in flume_cases()]
    rds = np.linspace(0.5, 1.5, args.rd_count) if args.rd_count > 1 else [1.0]
    # R_d from 0.5 to 1.5 times the default d_s / 2
    specs = [dataclasses.replace(ChannelSpec.from_case(t), rd=r * SPHERE_DIAMETER / 2)
             for t in ids for r in rds]
    settings = EnsembleSettings(dp=args.dp, members=args.members, columns=args.columns,
                                length_over_h=2.0, buckets=args.buckets)
    n_members = len(specs) * args.members
    print(f"backend {jax.default_backend()}, {jax.devices()[0].device_kind}; d_p = {args.dp} m,"
          f" {len(ids)} tests x {args.rd_count} R_d x {args.members} members = {n_members},"
          f" L = " + (f"{args.columns} d_p" if args.columns else "2 H"))
    total = {m: 0.0 for m in args.modes}
    slots_all = active_all = 0
    sizes = [channel_particles(sp, settings) for sp in specs]
    for i, group in enumerate(best_cuts(sizes, args.buckets)):
        batch = bucket_batch(group, specs, settings, SPHERE_DIAMETER)
        active = int(np.sum(np.asarray(batch.tags.active)))
        slots = batch.cfg.capacity * batch.size
        slots_all, active_all = slots_all + slots, active_all + active
        line = (f"bucket {i}: {batch.size:3d} members, {min(sizes[j] for j in group)}-"
                f"{batch.cfg.capacity} slots, padding {1 - active / slots:5.1%}")
        for mode in args.modes:
            per_step, compile_s, cfg = time_bucket(batch, mode, args.chunks, args.repeats)
            total[mode] += per_step
            line += (f" | {mode}: {per_step * 1e3:8.1f} ms/step, {batch.size / per_step:8.1f}"
                     f" member-steps/s, {active / per_step:.3e} particle-steps/s (compile"
                     f" {compile_s:.0f} s, rebuild every {cfg.rebuild_every})")
        print(line, flush=True)
    print(f"padding waste over all buckets: {1 - active_all / slots_all:.1%}")
    flat = None
    if args.flat:  # one channel of the same particle count, one member
        deep = max(specs, key=lambda sp: sp.depth)
        per_column = channel_particles(deep, dataclasses.replace(settings, columns=1))
        one = dataclasses.replace(settings, members=1, columns=max(10, round(active_all
                                                                             / per_column)))
        batch = bucket_batch([0], [deep], one, SPHERE_DIAMETER)
        n_flat = int(np.sum(np.asarray(batch.tags.active)))
        per_step, compile_s, cfg = time_bucket(batch, "map", args.chunks, args.repeats)
        flat = (n_flat, per_step)
        print(f"one channel ({deep.test_id}, {one.columns} columns, {n_flat} particles):"
              f" {per_step * 1e3:.1f} ms/step, {n_flat / per_step:.3e} particle-steps/s"
              f" (compile {compile_s:.0f} s, rebuild every {cfg.rebuild_every})", flush=True)
    for mode, sec in total.items():
        print(f"{mode}: one step of all {n_members} members {sec * 1e3:.1f} ms ->"
              f" {n_members / sec:.1f} member-steps/s, {active_all / sec:.3e} particle-steps/s")
        if flat is not None:
            print(f"  against one channel of {flat[0]} particles: {sec / flat[1]:.2f} x its"
                  f" time per step for {active_all / flat[0]:.2f} x its particles")


if __name__ == "__main__":
    main()
