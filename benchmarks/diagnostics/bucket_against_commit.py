"""The calibration's own workload with today's rate evaluation and with an earlier commit's, side
by side in one process: the twelve flume tests' 2D channels at the calibration's settings (d_p =
4 mm unless --dp; `calibration.ensemble.DEFAULT_SETTINGS`: 10 columns, 3 members per test, three
buckets of similar size; `lax.map` over a bucket's members as on the CPU), each bucket's 30-step
leapfrog chunk compiled once with the commit's `jaxsph/physics/rates.py` and once with today's
(`rates_against_commit.rates_of_commit`, swapped into the integrator before tracing), then timed
in turn `--rounds` times.

Run by hand (not part of the test suite), from the repository:

    python benchmarks/diagnostics/bucket_against_commit.py --commit 62104b8

Reported per bucket: the medians of ms per step, the median of the rounds' ratios today /
commit, and the largest velocity difference of the two codes' chunks from the same carry. A
calibration's scenes are small (200 to 300 slots a member at 4 mm), where a step's cost is more
the number of XLA operations than the pair arithmetic, unlike `step_throughput.py`'s 10^4.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))
import rates_against_commit as rac  # noqa: E402
from batch_throughput import calibration_buckets, warm_bucket  # noqa: E402
from step_throughput import machine  # noqa: E402

import jaxsph.integrate as integrate  # noqa: E402


def compile_bucket(mod, batch):
    """The bucket's chunk traced with mod's rate functions, and its warm carry."""
    integrate.compute_rates, integrate.drift_rates = mod.compute_rates, mod.drift_rates
    try:
        fn, warm, cfg, _ = warm_bucket(batch, "map")
    finally:
        integrate.compute_rates = rac.today.compute_rates
        integrate.drift_rates = rac.today.drift_rates
    return dict(fn=fn, warm=warm, params=batch.params, steps=cfg.shepard_every, t=[])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--commit", required=True)
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args(argv)
    print(machine())
    earlier = rac.rates_of_commit(args.commit)
    settings, batches = calibration_buckets(args.dp)
    buckets = [(batch, compile_bucket(earlier, batch), compile_bucket(rac.today, batch))
               for batch in batches]
    for _ in range(args.rounds):
        for _, a, b in buckets:
            for r in (a, b):
                t0 = time.perf_counter()
                jax.block_until_ready(r["fn"](r["warm"], r["params"]).state)
                r["t"].append((time.perf_counter() - t0) / r["steps"])
    print(f"\nd_p = {args.dp} m, {settings.columns} columns, {settings.members} members per test,"
          f" lax.map over members, {args.rounds} rounds")
    for i, (batch, a, b) in enumerate(buckets):
        du = float(jax.numpy.max(jax.numpy.abs(a["fn"](a["warm"], a["params"]).state.vel
                                               - b["fn"](b["warm"], b["params"]).state.vel)))
        ratio = np.median(np.array(b["t"]) / np.array(a["t"]))
        print(f"bucket {i}: {batch.size:2d} members x {batch.cfg.capacity} slots: {args.commit} "
              f"{1e3 * np.median(a['t']):.2f} ms/step, today {1e3 * np.median(b['t']):.2f}, "
              f"today / {args.commit} {ratio:.3f}, max |du| {du:.1e} m/s", flush=True)


if __name__ == "__main__":
    main()
