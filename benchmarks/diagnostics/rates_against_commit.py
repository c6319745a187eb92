"""The step's cost by near-bed term with today's rate evaluation and with an earlier commit's,
side by side in one process: `step_terms.py`'s variants (the spec-era options, each of the default
scheme's departures from them alone, the default), each compiled twice, once with the earlier
commit's `jaxsph/physics/rates.py` (read with `git show`, run against today's other modules) and
once with today's, by swapping the integrator's rate functions before tracing.

Run by hand (not part of the test suite), from the repository:

    python benchmarks/diagnostics/rates_against_commit.py --commit 89e7cad
    python benchmarks/diagnostics/rates_against_commit.py --commit 89e7cad --variants default

Every round runs each program's 30-step leapfrog chunk in turn (this machine's speed drifts up to
2 times within minutes, and a busy machine's more); reported are the medians over the rounds of
each round's particle-steps/s over today's spec-era variant's, and today's time over the
commit's, with the largest velocity difference of the two codes' chunks (float32 round-off).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import types

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))
import step_terms  # noqa: E402
from step_terms import VARIANTS, prepare, run_chunk  # noqa: E402
from step_throughput import machine  # noqa: E402

import jaxsph.integrate as integrate  # noqa: E402
from jaxsph.physics import rates as today  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")


def rates_of_commit(commit: str):
    """The module jaxsph/physics/rates.py of `commit`, executed against today's package."""
    src = subprocess.check_output(["git", "-C", ROOT, "show", f"{commit}:jaxsph/physics/rates.py"])
    mod = types.ModuleType(f"rates_{commit}")
    exec(compile(src.decode(), f"rates@{commit}", "exec"), mod.__dict__)
    return mod


def compile_with(mod, size, options):
    """prepare() (step_terms) with mod's rate functions traced into the chunk; the chunk cache
    is cleared first, so that no program of the other code is reused. Not `jax.clear_caches()`:
    it makes every program compiled before it trace again at its next call, and a chunk traced
    again reads the integrator's rate functions of that moment (today's): until 2026-12-24 this
    script compared today's code with itself for every variant but the last compiled."""
    sys.modules["jaxsph.simulate"]._compiled_chunk.cache_clear()
    integrate.compute_rates, integrate.drift_rates = mod.compute_rates, mod.drift_rates
    step_terms.compute_rates = mod.compute_rates
    try:
        return prepare(size, options)
    finally:
        integrate.compute_rates, integrate.drift_rates = today.compute_rates, today.drift_rates
        step_terms.compute_rates = today.compute_rates


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--commit", required=True)
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args(argv)
    print(machine())
    earlier = rates_of_commit(args.commit)
    names = args.variants if "spec-era" in args.variants else ["spec-era"] + args.variants
    runs = {}
    for name in names:
        for code, mod in ((args.commit, earlier), ("today", today)):
            runs[name, code] = compile_with(mod, args.size, VARIANTS[name])
    times = {k: [] for k in runs}
    for _ in range(args.rounds):
        for k, v in runs.items():
            times[k].append(run_chunk(v))
    ref = runs["spec-era", "today"]
    ref_t = np.array(times["spec-era", "today"])
    print(f"\nleapfrog, about {args.size} particles, {args.rounds} rounds; ratio: particle-steps/s"
          f" over today's spec-era variant's (median of the rounds' ratios)")
    print(f"{'variant':>15} {'code':>8} {'N':>6} {'ms/step':>8} {'ratio':>6} "
          f"{'today / commit':>14} {'max |du| [m/s]':>14}")
    for (name, code), v in runs.items():
        t = np.array(times[name, code])
        ratio = np.median((v["n"] / t) / (ref["n"] / ref_t))
        other = np.array(times[name, args.commit])
        rel = np.median(t / other)
        du = float(jax.numpy.max(jax.numpy.abs(
            v["fn"](v["warm"], v["params"]).state.vel
            - runs[name, args.commit]["fn"](runs[name, args.commit]["warm"],
                                            v["params"]).state.vel)))
        print(f"{name:>15} {code:>8} {v['n']:>6d} {1e3 * np.median(t):>8.3f} {ratio:>6.3f} "
              f"{rel:>14.3f} {du:>14.2e}", flush=True)


if __name__ == "__main__":
    main()
