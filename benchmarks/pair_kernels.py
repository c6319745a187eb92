"""The pair arithmetic's two forms, side by side in one process: the neighbour sums of each pass
as one fused reduction (`rates.pair_sums`) with unchecked gathers (`neighbors.take`), against
the form before issue 16's second round (each sum a product with ones, jnp's checked indexing).

Run by hand (not part of the test suite):

    python benchmarks/pair_kernels.py
    python benchmarks/pair_kernels.py --sizes 700 2500 10000 40000 --rounds 20
    python benchmarks/pair_kernels.py --scene poiseuille --dtype float64   # the peers' box

For each size and integrator the benchmark scene of `step_throughput.py` (periodic channel at
d_p = 2 mm, the consistent scheme, cell order on) is compiled three times, with the earlier
sums and gathers, with the unchecked gathers alone, and with both changes (the library's
code), by swapping the module functions before tracing. The three compiled chunks then run in
turn, `--rounds` times, each round one 30-step chunk of each from the same carry; the median of
the per-round ratios to the earlier form is reported (this machine's speed drifts up to 2.5
times within minutes, so only ratios within a round are compared). Each form's velocities after
one chunk are compared with the earlier form's (float32 round-off only). --scene poiseuille
times instead the laminar box of `benchmarks/peers.py` (9 975 particles, k17 scheme, no ghosts;
--sizes is then ignored), --dtype float64 in double precision.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from step_throughput import clean_warm_chunk, machine, make_scene

import jaxsph
from jaxsph import neighbors
from jaxsph.integrate import init_carry, make_chunk
from jaxsph.physics import pairs as rates  # (the pair sums and gathers: physics.pairs)


def _indexed(a, j):
    return a[j]


def _products(xs):
    return tuple(rates.pair_sum(x) for x in xs)


FORMS = {  # (rates' gathers, the build's gathers, the fused sums)
    "before": (_indexed, _indexed, _products),
    "gathers": (rates.take, neighbors.take, _products),
    "library": (rates.take, neighbors.take, rates._fused_sums),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2500, 10000, 40000])
    ap.add_argument("--integrators", nargs="+", default=["leapfrog", "predictor-corrector"])
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--scene", choices=("channel", "poiseuille"), default="channel")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    args = ap.parse_args(argv)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    if args.scene == "poiseuille":
        args.sizes = [9975]
    print(machine())
    print(f"{'N':>7} {'integrator':>19} {'form':>8} {'ms/step min':>11} {'median':>8} "
          f"{'ratio':>6} {'max |du| [m/s]':>14}")
    library = (rates.take, neighbors.take, rates._fused_sums)
    for n in args.sizes:
        for integrator in args.integrators:
            if args.scene == "poiseuille":
                dp = 0.0005
                scene = jaxsph.poiseuille(width=100 * dp, dp=dp, length=95 * dp, body_force=1.0,
                                          nu=1.0e-6, dtype=args.dtype, integrator=integrator)
            else:
                scene = make_scene(n, integrator, "consistent", "shuffled", reorder=True,
                                   dtype=args.dtype)
            carry0 = init_carry(scene.state, scene.tags, scene.params, 1.0e6)
            _, warm, cfg, _ = clean_warm_chunk(scene.cfg, 1, carry0, scene.params)
            fns, outs = {}, {}
            for form, funcs in FORMS.items():
                rates.take, neighbors.take, rates._fused_sums = funcs
                try:
                    fn = jax.jit(make_chunk(cfg, 1, None, None))
                    outs[form] = jax.block_until_ready(fn(warm, scene.params))  # traced here
                finally:
                    rates.take, neighbors.take, rates._fused_sums = library
                fns[form] = fn
            times = {form: [] for form in fns}
            for _ in range(args.rounds):
                for form, fn in fns.items():
                    t0 = time.perf_counter()
                    jax.block_until_ready(fn(warm, scene.params).state)
                    times[form].append((time.perf_counter() - t0) / cfg.shepard_every)
            base = np.array(times["before"])
            for form, t in times.items():
                t = np.array(t)
                du = float(jnp.max(jnp.abs(outs[form].state.vel - outs["before"].state.vel)))
                flags = int(outs[form].flags)
                note = "" if not flags else f"  flags {flags}"
                print(f"{scene.n_particles:>7d} {integrator:>19} {form:>8} {1e3 * t.min():>11.3f} "
                      f"{1e3 * np.median(t):>8.3f} {np.median(t / base):>6.3f} {du:>14.2e}{note}",
                      flush=True)


if __name__ == "__main__":
    main()
