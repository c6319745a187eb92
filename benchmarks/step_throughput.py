"""Step throughput of the particle solver: particle-steps per second against the particle count.

Run by hand (not part of the test suite):

    python benchmarks/step_throughput.py
    python benchmarks/step_throughput.py --sizes 2000 10000 40000 --repeats 5 --blocks 2
    python benchmarks/step_throughput.py --sizes 10000 --integrators predictor-corrector leapfrog
    python benchmarks/step_throughput.py --reorder off on --order shuffled   # side by side
    python benchmarks/step_throughput.py --sizes 10000 --integrators leapfrog --repeats 20

One step is one full predictor-corrector step, i.e. two evaluations of the rates (Eqs. 16, 17)
(or, with --integrators leapfrog, one kick-drift-kick step with one evaluation),
plus its share of the neighbour-list rebuilds (every `rebuild_every` steps) and Shepard filters
(every `shepard_every` steps). The scenes are periodic open channels at d_p = 2 mm (the spec's
resolution) with the mixing-length closure and the roughness drag on, in JAX's default float32,
started from a uniform 0.5 m/s so that particles move and the lists change, in the default 2D
scheme ("consistent", with surface ghosts) unless --scheme says otherwise. The particles start
in a random order (--order shuffled, the default: after tens of seconds of a sheared flow the
slots of neighbours are scattered) or in the lattice's row order (--order lattice); --reorder
on / off times each size with and without `Config.reorder` (cell-ordered particles). The depth
is fixed (H = 50 mm, 25 fluid rows over 3 bed rows) and the length L is chosen to hit each size,
so every size has the same work per particle and the fitted exponent measures the scaling alone.

Each size is run with the default scheme's near-bed discretisation and with the spec-era options
(--near-bed; spec-era: the dummy wall, the divergence form of the SPS term, 1-point drag and the
bed datum, which has fewer fluid rows than the default crest datum: 9 996 particles against
12 138 at the same target), interleaved in one process: every round runs `--chunks` chunks of
each in turn, since this machine's speed drifts up to 2 times within minutes, and the ratio of
their particle-steps/s is the median of the rounds' ratios. The cost per pair is the process's
CPU time per step over the pairs within the kernel support times the rate evaluations per step
(the pair passes, the neighbour build's share and the per-particle work together), to set
against the ~10 ns per pair that one pass's pair arithmetic costs in XLA's scalar CPU loops
(benchmarks/diagnostics/step_terms.py).

Compilation is excluded: each size is compiled once (`compiled_chunk`) and run once as a warm-up;
then `--chunks` chunks are timed, `--repeats` rounds, and the median is reported.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxsph
from jaxsph import ghosts, neighbors, status
from jaxsph.integrate import init_carry
from jaxsph.physics.rates import compute_rates, shepard_density
from jaxsph.simulate import compiled_chunk, grow

DP = 0.002  # m
DEPTH = 0.05  # m
ROWS = int(round(DEPTH / DP)) + 3  # fluid rows + bed rows per lattice column
U0 = 0.5  # m/s, initial uniform streamwise velocity


EVALUATIONS = {"predictor-corrector": 2, "leapfrog": 1}  # rate evaluations per step
NEAR_BED = {  # Config.wall, sps, drag_points and the channel's datum
    "default": {},  # the default scheme's own: no-slip wall, Laplacian form, 2-point drag, crest
    "spec-era": dict(wall="dummy", sps="divergence", drag_points=1, datum="bed"),
}


def make_scene(target: int, integrator: str = "predictor-corrector", scheme: str = "consistent",
               order: str = "lattice", **cfg_kw):
    """A periodic channel with about `target` particles (columns of ROWS particles), its slots
    in the lattice's row order or shuffled (a seeded permutation; the same physical scene)."""
    columns = max(int(round(target / ROWS)), 10)
    scene = jaxsph.channel(
        depth=DEPTH, slope=0.004, rd=0.012, dp=DP, length=columns * DP,
        velocity=lambda z: U0 * np.ones_like(z), turbulence="mixing-length", drag=True,
        integrator=integrator, scheme=scheme, **cfg_kw,
    )
    if order == "shuffled":
        perm = np.random.default_rng(0).permutation(scene.cfg.capacity)
        scene = dataclasses.replace(scene, state=jax.tree.map(lambda a: a[perm], scene.state),
                                    tags=jax.tree.map(lambda a: a[perm], scene.tags))
    return scene


def _ready(carry):
    jax.block_until_ready(carry.state)
    return carry


def clean_warm_chunk(cfg, blocks: int, carry0, params, before_attempt=None, compile=None):
    """Compiles and runs one chunk from carry0, growing the capacities after an overflow (as
    simulate() would) until a chunk runs clean; raises if the scene (or a member of a batch)
    became unstable.

    Returns (fn, warm, cfg, seconds): the compiled chunk, its clean output, the configuration it
    needed, and the seconds of the last attempt (compile + first run). `before_attempt()` is
    called before each attempt (e.g. to reset counters of what the tracing does). `compile(cfg)`
    gives the chunk to run (default: the single scene's `compiled_chunk`).
    """
    while True:
        if before_attempt is not None:
            before_attempt()
        fn = compile(cfg) if compile else compiled_chunk(cfg, blocks, None, False)
        t0 = time.perf_counter()
        warm = _ready(fn(carry0, params))
        seconds = time.perf_counter() - t0
        flags = int(np.bitwise_or.reduce(np.ravel(np.asarray(warm.flags))))  # a batch: any member
        if flags & status.CAPACITY:
            cfg = grow(cfg, warm, flags)
            continue
        if flags:
            raise RuntimeError(f"benchmark scene became unstable: {status.describe(flags)}")
        return fn, warm, cfg, seconds


def time_steps(scene, *, blocks: int, chunks: int, repeats: int):
    """Median seconds per step of `chunks` chunks of `blocks` blocks, and the config used."""
    tags, params = scene.tags, scene.params
    carry0 = init_carry(scene.state, tags, params, 1.0e6)  # t_left: never the limiting factor
    # compile + first run, not timed
    fn, warm, cfg, compile_s = clean_warm_chunk(scene.cfg, blocks, carry0, params)
    steps_per_chunk = blocks * cfg.shepard_every
    times = []
    for _ in range(repeats):
        carry = warm
        t0 = time.perf_counter()
        for _ in range(chunks):
            carry = fn(carry, params)
        _ready(carry)
        times.append(time.perf_counter() - t0)
        if int(carry.flags) or int(carry.steps) != steps_per_chunk:
            raise RuntimeError(f"timed chunk was not clean: {status.describe(int(carry.flags))}, "
                               f"{int(carry.steps)} of {steps_per_chunk} steps")
    per_step = np.median(times) / (chunks * steps_per_chunk)
    return per_step, np.array(times) / (chunks * steps_per_chunk), cfg, compile_s


def pair_count(state, tags, params, cfg) -> int:
    """Pairs within the kernel support of the active particles (their surface ghosts among the
    neighbours), in the cell order a chunk keeps."""
    from jaxsph.physics.pairs import pair_geometry

    nbrs = jax.jit(ghosts.build, static_argnums=3)(state.pos, tags, params, cfg)
    ext = ghosts.extend(state, tags, nbrs, params, cfg)[0] if cfg.ghost_capacity else state
    valid = pair_geometry(state.pos, nbrs, params.length, cfg, ext.pos).valid
    return int(np.sum(np.asarray(valid) & np.asarray(tags.active)[None]))


def time_interleaved(scenes, *, blocks: int, chunks: int, repeats: int):
    """Seconds per step (wall and process CPU) of each scene's chunks, the scenes run in turn
    in every round. Returns per scene (wall [repeats], cpu [repeats], cfg, compile s, pairs)."""
    runs = []
    for scene in scenes:
        tags, params = scene.tags, scene.params
        carry0 = init_carry(scene.state, tags, params, 1.0e6)  # t_left: never the limit
        fn, warm, cfg, compile_s = clean_warm_chunk(scene.cfg, blocks, carry0, params)
        runs.append(dict(fn=fn, warm=warm, cfg=cfg, compile_s=compile_s, params=params,
                         wall=[], cpu=[], pairs=pair_count(warm.state, warm.tags, params, cfg)))
    for _ in range(repeats):
        for r in runs:
            steps = chunks * blocks * r["cfg"].shepard_every
            carry = r["warm"]
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(chunks):
                carry = r["fn"](carry, r["params"])
            _ready(carry)
            r["wall"].append((time.perf_counter() - t0) / steps)
            r["cpu"].append((time.process_time() - c0) / steps)
            if int(carry.flags) or int(carry.steps) != blocks * r["cfg"].shepard_every:
                raise RuntimeError(f"timed chunk was not clean: "
                                   f"{status.describe(int(carry.flags))}")
    return [(np.array(r["wall"]), np.array(r["cpu"]), r["cfg"], r["compile_s"], r["pairs"])
            for r in runs]


def time_pieces(scene, cfg, repeats: int):
    """Median seconds of one neighbour build, one compute_rates evaluation, one Shepard filter."""
    build = jax.jit(ghosts.build, static_argnums=3)
    rates = jax.jit(compute_rates, static_argnums=(4, 5))
    shepard = jax.jit(shepard_density, static_argnums=4)
    st, tags, params = scene.state, scene.tags, scene.params
    # the chunk's own order and bed slots: with the extrapolated bed, the bed first and its
    # passes over the bed's slots alone (make_chunk's bed_first)
    bed_slots = cfg.bed_slots if cfg.reorder and cfg.bed_extrapolated else 0
    if cfg.reorder:  # the slots in the cell order a chunk keeps them in
        bed = (tags.kind == jaxsph.BED) & tags.active if bed_slots else None
        order = neighbors.cell_order(st.pos, tags.active, params.length, cfg, bed)
        st, tags = jax.tree.map(lambda a: a[order], st), jax.tree.map(lambda a: a[order], tags)
    nbrs = jax.block_until_ready(build(st.pos, tags, params, cfg))
    jax.block_until_ready(rates(st, tags, nbrs, params, cfg, bed_slots))
    calls = 10

    def med(f):
        out = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(calls):
                r = f()
            jax.block_until_ready(r)
            out.append((time.perf_counter() - t0) / calls)
        return float(np.median(out))

    t_build = med(lambda: build(st.pos, tags, params, cfg))
    t_rates = med(lambda: rates(st, tags, nbrs, params, cfg, bed_slots))
    jax.block_until_ready(shepard(st, tags, nbrs, params, cfg))
    t_shepard = med(lambda: shepard(st, tags, nbrs, params, cfg))
    return t_build, t_rates, t_shepard, int(nbrs.max_count)


def machine() -> str:
    dev = jax.devices()[0]
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return "\n".join([
        f"platform : {platform.platform()} ({platform.machine()}), "
        f"python {platform.python_version()}",
        f"cpus     : {os.cpu_count()} (usable {usable}), load average {load}",
        f"jax      : {jax.__version__}, backend {jax.default_backend()}, device {dev.device_kind}"
        f" ({dev}), default float {jnp.zeros(()).dtype}",
    ])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 10000, 40000],
                    help="target particle counts (default: 2000 10000 40000)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repetitions, median reported")
    ap.add_argument("--blocks", type=int, default=1,
                    help="blocks of shepard_every (30) steps per compiled chunk")
    ap.add_argument("--chunks", type=int, default=2, help="chunks per timed repetition")
    ap.add_argument("--integrators", nargs="+", default=["predictor-corrector"],
                    choices=sorted(EVALUATIONS), help="time each size with each (side by side)")
    ap.add_argument("--pieces-size", type=int, default=10000,
                    help="size at which the neighbour build and one rates evaluation are timed")
    ap.add_argument("--scheme", default="consistent", choices=("consistent", "k17"),
                    help="the 2D scheme (default: consistent, the default of jaxsph.channel)")
    ap.add_argument("--order", default="shuffled", choices=("shuffled", "lattice"),
                    help="the particles' initial slot order (default: shuffled)")
    ap.add_argument("--reorder", nargs="+", default=["on"], choices=("on", "off"),
                    help="Config.reorder settings, each size timed with each (side by side)")
    ap.add_argument("--near-bed", nargs="+", default=list(NEAR_BED), choices=list(NEAR_BED),
                    help="near-bed options, interleaved in one process (the ratio is to the "
                         "last; default: default spec-era)")
    args = ap.parse_args(argv)

    print(machine())
    print(f"scene    : periodic channel, H = {DEPTH} m, d_p = {DP} m, {ROWS} rows (3 bed) in the"
          f" bed datum, mixing length + drag, u0 = {U0} m/s, scheme {args.scheme}, slots "
          f"{args.order}; near bed: " + "; ".join(f"{k} {NEAR_BED[k] or 'the scheme default'}"
                                                  for k in args.near_bed))
    print(f"timing   : {args.chunks} chunks x {args.blocks} x 30 steps per round, the variants in"
          f" turn, median of {args.repeats} rounds; compile excluded")
    print()
    print(f"{'integrator':>19} {'reorder':>7} {'near bed':>8} {'N':>7} {'L [m]':>7} {'K':>4} "
          f"{'pairs':>7} {'compile s':>9} {'ms/step':>8} {'spread':>13} {'p-steps/s':>10} "
          f"{'ratio':>6} {'CPU ns/pair':>11}")
    ns, per_steps = {}, {}
    for target in args.sizes:
        for integrator in args.integrators:  # side by side at each size: the load is shared
            for reorder in args.reorder:
                scenes = [make_scene(target, integrator, args.scheme, args.order,
                                     reorder=reorder == "on", **NEAR_BED[nb])
                          for nb in args.near_bed]
                out = time_interleaved(scenes, blocks=args.blocks, chunks=args.chunks,
                                       repeats=args.repeats)
                base_n, base_wall = scenes[-1].n_particles, out[-1][0]
                for nb, scene, (wall, cpu, cfg, compile_s, pairs) in zip(
                        args.near_bed, scenes, out, strict=True):
                    n = scene.n_particles
                    per_step = float(np.median(wall))
                    ns.setdefault((integrator, reorder, nb), []).append(n)
                    per_steps.setdefault((integrator, reorder, nb), []).append(per_step)
                    # particle-steps/s over the last variant's, the median of the rounds' ratios
                    ratio = float(np.median((n / wall) / (base_n / base_wall)))
                    ns_pair = 1e9 * float(np.median(cpu)) / (EVALUATIONS[integrator] * pairs)
                    spread = f"{1e3 * wall.min():.2f}-{1e3 * wall.max():.2f}"
                    print(f"{integrator:>19} {reorder:>7} {nb:>8} {n:>7d} "
                          f"{float(scene.params.length):>7.3f} {cfg.max_neighbors:>4d} "
                          f"{pairs:>7d} {compile_s:>9.1f} {1e3 * per_step:>8.3f} {spread:>13} "
                          f"{n / per_step:>10.3e} {ratio:>6.3f} {ns_pair:>11.1f}", flush=True)
    for (integrator, reorder, nb), sizes in ns.items():
        if len(sizes) >= 2:
            slope, _ = np.polyfit(np.log(sizes), np.log(per_steps[integrator, reorder, nb]), 1)
            print(f"\n{integrator}, reorder {reorder}, {nb}: cost per step ~ N^{slope:.3f} "
                  f"(log-log least squares over {len(sizes)} sizes; 1 = linear)")
    print(f"\nratio: particle-steps/s over {args.near_bed[-1]}'s, the median over the "
          f"{args.repeats} rounds of each round's ratio; CPU ns/pair: the process's CPU time per "
          "step over the pairs within the support and the rate evaluations per step")

    scene = make_scene(args.pieces_size, scheme=args.scheme, order=args.order)
    t_build, t_rates, t_shepard, kmax = time_pieces(scene, scene.cfg, args.repeats)
    cfg = scene.cfg
    print(f"\npieces at N = {scene.n_particles}, default near bed (median of {args.repeats} x 10"
          " calls, jitted alone, slots in the chunk's cell order, bed first):")
    print(f"  neighbour build      : {1e3 * t_build:8.3f} ms  (largest count {kmax}, K = "
          f"{cfg.max_neighbors}, cell capacity {cfg.cell_capacity})")
    print(f"  compute_rates (once) : {1e3 * t_rates:8.3f} ms")
    print(f"  Shepard filter       : {1e3 * t_shepard:8.3f} ms  (once per {cfg.shepard_every}"
          " steps)")
    est = 2 * t_rates + t_build / cfg.rebuild_every
    print(f"  2 x rates + build / {cfg.rebuild_every} = {1e3 * est:.3f} ms per step "
          "(the rest of a step is the update, checks and the Shepard filter)")


if __name__ == "__main__":
    main()
