"""The calibration's buckets stacked (`jaxsph.stacked`) against the same members mapped one by
one (`lax.map`, the CPU's default for other batches): seconds per step of each bucket's chunk,
the two programs interleaved over --rounds rounds from the same warm carry, and the largest
velocity difference after the first chunk (float32 round-off: the pair sums in another order).

The buckets are those `jaxsph calibrate --model sph` runs (the twelve tests x 3 members at d_p,
cut by `calibration.ensemble.best_cuts`), each warmed by one clean chunk in map mode
(`batch_throughput.warm_bucket`), whose grown configuration both programs then use. With
--observer the chunks carry the calibration's own observer (`RowObserver`, its rows' profile),
which the stacked chunk runs vmapped over the members.

Run by hand, from the repository:

    python benchmarks/stacked_buckets.py [--dp 0.004] [--blocks 2] [--rounds 7] [--observer]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
from batch_throughput import calibration_buckets, warm_bucket
from step_throughput import machine

from calibration.ensemble.observe import RowObserver
from jaxsph.batch import over_members
from jaxsph.integrate import init_carry, make_chunk
from jaxsph.stacked import Stacked


def timed(fn, carry, params):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(carry, params, None))
    return out, time.perf_counter() - t0


def measure(batch, blocks: int, rounds: int, observed: bool):
    _, _, cfg, _ = warm_bucket(batch, "map")  # the capacities a clean chunk needs
    obs = None
    if observed:  # as calibration.ensemble.run sets it up (bins: the deepest rows and two)
        rows = int(np.max(np.asarray(batch.params.depth)) / cfg.dp) + 2
        obs = RowObserver(n_bins=rows, dp=cfg.dp, offset=0.5 if cfg.noslip else 0.0)
    carry0 = jax.vmap(lambda s, t, p: init_carry(s, t, p, 1e6, observer=obs))(
        batch.state, batch.tags, batch.params)
    f_map = jax.jit(over_members(make_chunk(cfg, blocks, obs), in_axes=(0, 0, None),
                                 mode="map"))
    f_stk = jax.jit(make_chunk(cfg, blocks, obs, stack=Stacked(cfg)))
    a, _ = timed(f_map, carry0, batch.params)
    b, _ = timed(f_stk, carry0, batch.params)
    flags = int(np.bitwise_or.reduce(np.ravel(np.asarray(a.flags) | np.asarray(b.flags))))
    dv = float(np.abs(np.asarray(a.state.vel) - np.asarray(b.state.vel)).max())
    scale = float(np.abs(np.asarray(a.state.vel)).max())
    t_map, t_stk = [], []
    for _ in range(rounds):
        a, t = timed(f_map, a, batch.params)
        t_map.append(t)
        b, t = timed(f_stk, b, batch.params)
        t_stk.append(t)
    steps = blocks * cfg.shepard_every
    speed = float(np.median(np.array(t_map) / np.array(t_stk)))
    return (batch.params.rd.shape[0], cfg.capacity, 1e3 * np.median(t_map) / steps,
            1e3 * np.median(t_stk) / steps, speed, dv, scale, flags)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--blocks", type=int, default=2, help="blocks of 30 steps per chunk")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--observer", action="store_true", help="with the calibration's observer")
    args = ap.parse_args(argv)
    print(machine())
    _, batches = calibration_buckets(args.dp)
    print(f"\nd_p = {args.dp} m, chunks of {args.blocks * 30} steps, medians of {args.rounds}"
          " interleaved rounds, " + ("with" if args.observer else "without")
          + " the calibration's observer")
    print("bucket members slots | ms/step map | ms/step stacked | speed | max |du| after one"
          " chunk | flags")
    total_map = total_stk = 0.0
    for i, batch in enumerate(batches):
        m, cap, t_map, t_stk, speed, dv, scale, flags = measure(batch, args.blocks, args.rounds,
                                                                args.observer)
        total_map, total_stk = total_map + t_map, total_stk + t_stk
        print(f"{i:6d} {m:7d} {cap:5d} | {t_map:11.2f} | {t_stk:15.2f} | {speed:4.2f}x |"
              f" {dv:.1e} of {scale:.2f} m/s | {flags}")
    print(f"all buckets, one step each: map {total_map:.2f} ms, stacked {total_stk:.2f} ms,"
          f" {total_map / total_stk:.2f}x")


if __name__ == "__main__":
    main()
