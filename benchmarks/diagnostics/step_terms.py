"""Where the default 2D scheme's step cost goes, by near-bed term: the spec-era options (dummy
wall, divergence form of the SPS term, 1-point drag, bed datum) and each of the default's
departures from them added alone, then all of them (the default), side by side in one process.

Run by hand (not part of the test suite):

    python benchmarks/diagnostics/step_terms.py
    python benchmarks/diagnostics/step_terms.py --size 10000 --rounds 10
    python benchmarks/diagnostics/step_terms.py --gathers   # the pair loop's gather forms
    taskset -c 0 python benchmarks/diagnostics/step_terms.py --closure   # where nu_ab is made

Each variant is the step benchmark's scene (`benchmarks/step_throughput.py`: periodic channel,
H = 50 mm, d_p = 2 mm, the consistent scheme, slots shuffled, cell order on) with about --size
particles, leapfrog. For each variant one 30-step chunk and one `compute_rates` evaluation (jitted
alone, on the chunk's cell-ordered state with its bed slots) are compiled; then every round runs
each variant's chunk and rates in turn, and the medians over the rounds are reported with each
round's ratio to the spec-era variant (this machine's speed drifts up to 2 times within minutes,
so only ratios within a round are compared). The cost per pair is the step's time over the
pairs within the kernel support (one evaluation per leapfrog step), per core used.

--gathers times instead one pair loop (three sums over 24 x 10^4 pairs of a gathered array)
whose neighbour-slot array is an argument, a concatenation of the particles' values and the
ghosts' copies computed in the same program (as the Laplacian form's strain rates were), the
same behind `lax.optimization_barrier`, or behind `rates.materialised` (a scatter); and the
same three sums without a gather, with a `jnp.sin` in one of them, or with `turbulence.sin_pi`.

--closure times one pair loop of the Laplacian form's kind (four sums over 24 x 10^4 pairs, two
of them scaled by the pair's eddy viscosity, `turbulence.pair_eddy_viscosity_per_pair` with
the wake term on) with the closure inside the fused reduction, with it made beforehand as its
own pair array (`rates.materialised`: an elementwise loop, which XLA's CPU code vectorises), and
with a product of the two strains in its place (the loop's cost without the closure).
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
from step_throughput import clean_warm_chunk, machine, make_scene  # noqa: E402

from jaxsph import ghosts, neighbors  # noqa: E402
from jaxsph.integrate import init_carry  # noqa: E402
from jaxsph.neighbors import take  # noqa: E402
from jaxsph.physics.rates import compute_rates, materialised, pair_geometry, pair_sums  # noqa: E402
from jaxsph.physics.turbulence import sin_pi  # noqa: E402
from jaxsph.state import BED  # noqa: E402

SPEC_ERA = {"wall": "dummy", "sps": "divergence", "drag_points": 1, "datum": "bed"}
DEFAULT = {"wall": "noslip", "sps": "laplacian", "drag_points": 2, "datum": "crest"}
VARIANTS = {
    "spec-era": SPEC_ERA,
    "+ laplacian": {**SPEC_ERA, "sps": "laplacian"},
    "+ noslip": {**SPEC_ERA, "wall": "noslip"},
    "+ 2-point drag": {**SPEC_ERA, "drag_points": 2},
    "+ crest datum": {**SPEC_ERA, "datum": "crest"},
    "default": DEFAULT,
}


def prepare(size, options):
    """The compiled chunk, its warm carry, the compiled rates with their arguments, the
    particle count and the pair count (pairs within the support, ghosts included)."""
    scene = make_scene(size, "leapfrog", "consistent", "shuffled", reorder=True, **options)
    carry0 = init_carry(scene.state, scene.tags, scene.params, 1.0e6)
    fn, warm, cfg, _ = clean_warm_chunk(scene.cfg, 1, carry0, scene.params)
    st, tags, params = warm.state, warm.tags, scene.params
    bed_slots = cfg.bed_slots if cfg.reorder and cfg.bed_extrapolated else 0
    bed = (tags.kind == BED) & tags.active if bed_slots else None  # the chunk's order: bed first
    order = neighbors.cell_order(st.pos, tags.active, params.length, cfg, bed)
    st, tags = jax.tree.map(lambda a: a[order], st), jax.tree.map(lambda a: a[order], tags)
    nbrs = jax.jit(ghosts.build, static_argnums=3)(st.pos, tags, params, cfg)
    ext = ghosts.extend(st, tags, nbrs, params, cfg)[0] if cfg.ghost_capacity else st
    pairs = int(np.sum(np.asarray(pair_geometry(st.pos, nbrs, params.length, cfg, ext.pos).valid)
                       & np.asarray(tags.active)[None]))
    rates = jax.jit(compute_rates, static_argnums=(4, 5))
    args = (st, tags, nbrs, params, cfg, bed_slots)
    jax.block_until_ready(rates(*args))
    return {"fn": fn, "warm": warm, "params": params, "rates": rates, "args": args,
            "n": scene.n_particles, "pairs": pairs, "steps": cfg.shepard_every}


def run_chunk(v):
    t0 = time.perf_counter()
    jax.block_until_ready(v["fn"](v["warm"], v["params"]).state)
    return (time.perf_counter() - t0) / v["steps"]


def run_rates(v, calls=10):
    t0 = time.perf_counter()
    for _ in range(calls):
        r = v["rates"](*v["args"])
    jax.block_until_ready(r)
    return (time.perf_counter() - t0) / calls


def gather_forms(rounds):
    """Best seconds of one pair loop per form of its gathered array (see the docstring)."""
    k, n, g = 24, 10000, 1800
    rng = np.random.default_rng(0)
    a = jax.numpy.asarray(rng.random((k, n), np.float32))
    j = jax.numpy.asarray(rng.integers(0, n + g, (k, n)).astype(np.int32))
    s = jax.numpy.asarray(rng.random(n, np.float32))
    keep = jax.numpy.asarray(rng.random(n) > 0.1)
    src = jax.numpy.asarray(rng.integers(0, n, g).astype(np.int32))

    def loop(x_nb):
        x = take(x_nb, j)
        return pair_sums(a * x, a * x * x, a + x)

    def slots(s, keep, src):
        own = jax.numpy.where(keep, s, 0.0)
        return jax.numpy.concatenate([own, own[src]])

    forms = {
        "stored": (lambda x: loop(x), (slots(s, keep, src),)),
        "concatenation": (lambda *c: loop(slots(*c)), (s, keep, src)),
        "barrier": (lambda *c: loop(jax.lax.optimization_barrier(slots(*c))), (s, keep, src)),
        "materialised": (lambda *c: loop(materialised(slots(*c))), (s, keep, src)),
        # the pair loop's arithmetic with a sine: jnp.sin (a C-library call per pair) against
        # turbulence.sin_pi, and without the gather
        "no gather": (lambda b: pair_sums(a * b, a + b, a * b * b), (a,)),
        "jnp.sin": (lambda b: pair_sums(a * jnp.sin(3.0 * b), a + b, a * b * b), (a,)),
        "sin_pi": (lambda b: pair_sums(a * sin_pi(b), a + b, a * b * b), (a,)),
    }
    fns = {name: jax.jit(f) for name, (f, _) in forms.items()}
    best = dict.fromkeys(forms, np.inf)
    for name, f in fns.items():
        jax.block_until_ready(f(*forms[name][1]))
    for _ in range(rounds):
        for name, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*forms[name][1]))
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def closure_forms(rounds):
    """Best seconds of one pair loop per place of its eddy-viscosity closure (the docstring)."""
    from jaxsph.physics.turbulence import pair_eddy_viscosity_per_pair

    k, n = 24, 10000
    rng = np.random.default_rng(0)
    j = jnp.asarray(np.clip(np.arange(n)[None, :] + rng.integers(-60, 60, (k, n)), 0, n - 1),
                    jnp.int32)
    x = jnp.asarray(np.arange(n) * 1e-3 + rng.random(n) * 1e-4, jnp.float32)
    z, u, w, strain = (jnp.asarray(rng.random(n), jnp.float32) for _ in range(4))

    def loop(x, z, u, w, strain, where):
        xb, zb, ub, wb, sb = (take(a, j) for a in (x, z, u, w, strain))
        if where == "none":
            nu = strain * sb
        else:
            nu = pair_eddy_viscosity_per_pair("mixing-length", strain, sb, z - 0.5 * (z - zb),
                                              depth=jnp.float32(2.0), dp=0.002,
                                              wake=jnp.float32(0.2))
            nu = materialised(nu) if where == "materialised" else nu
        rx = x - xb
        return jnp.stack(pair_sums(nu * (ub - u) * rx, nu * (wb - w) * rx, rx * rx,
                                   (zb - z) * rx))

    fns = {w: jax.jit(lambda *a, w=w: loop(*a, w)) for w in ("fused", "materialised", "none")}
    args = (x, z, u, w, strain)
    np.testing.assert_array_equal(np.asarray(fns["fused"](*args)),
                                  np.asarray(fns["materialised"](*args)))
    best = dict.fromkeys(fns, np.inf)
    for f in fns.values():
        jax.block_until_ready(f(*args))
    for _ in range(rounds):
        for name, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            best[name] = min(best[name], time.perf_counter() - t0)
    return best, k * n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--gathers", action="store_true", help="time the pair loop's gather forms")
    ap.add_argument("--closure", action="store_true",
                    help="time the pair loop with its eddy-viscosity closure fused or not")
    args = ap.parse_args(argv)
    print(machine())
    if args.closure:
        best, pairs = closure_forms(10 * args.rounds)
        print("(fused and materialised: the same sums, bit for bit)")
        for name, t in best.items():
            print(f"{name:>14}: {1e6 * t:7.0f} us (best of {10 * args.rounds}), "
                  f"{1e9 * t / pairs:5.2f} ns per pair")
        return
    if args.gathers:
        best = gather_forms(10 * args.rounds)
        for name, t in best.items():
            print(f"{name:>14}: {1e6 * t:7.0f} us (best of {10 * args.rounds}), "
                  f"{t / best['stored']:.2f} x stored")
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    names = args.variants if "spec-era" in args.variants else ["spec-era"] + args.variants
    vs = {name: prepare(args.size, VARIANTS[name]) for name in names}
    step = {k: [] for k in vs}
    rate = {k: [] for k in vs}
    for _ in range(args.rounds):
        for k, v in vs.items():
            step[k].append(run_chunk(v))
            rate[k].append(run_rates(v))
    ref_s, ref_r = np.array(step["spec-era"]), np.array(rate["spec-era"])
    print(f"\nleapfrog, {args.rounds} rounds, medians; ratios per round to spec-era; "
          f"{cores} cores")
    print(f"{'variant':>15} {'N':>6} {'pairs':>7} {'ms/step':>8} {'p-steps/s':>10} "
          f"{'per-particle ratio':>18} {'rates ms':>8} {'rates/particle ratio':>20} "
          f"{'ns/pair/core':>12}")
    for k, v in vs.items():
        s, r = np.array(step[k]), np.array(rate[k])
        n, n0 = v["n"], vs["spec-era"]["n"]
        # particle-steps/s relative to spec-era: (n / s) / (n0 / s0)
        ratio = np.median((n / s) / (n0 / ref_s))
        ratio_r = np.median((n / r) / (n0 / ref_r))
        ns_pair = 1e9 * np.median(s) * cores / v["pairs"]
        print(f"{k:>15} {n:>6d} {v['pairs']:>7d} {1e3 * np.median(s):>8.3f} "
              f"{n / np.median(s):>10.3e} {ratio:>18.3f} {1e3 * np.median(r):>8.3f} "
              f"{ratio_r:>20.3f} {ns_pair:>12.1f}", flush=True)


if __name__ == "__main__":
    main()
