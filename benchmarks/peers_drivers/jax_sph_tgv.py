"""jax-sph 0.1.0 on a 2D periodic Taylor-Green box: step throughput, one JSON line on stdout.

Run by `benchmarks/peers.py` with the python of jax-sph's own virtual environment (Python 3.10):

    python jax_sph_tgv.py --nx 100 --steps 100 --repeats 3 --dtype float32

The PyPI wheel of jax-sph 0.1.0 ships the library but not the tagged source's `cases/` and
`main.py`, so this driver sets up what `cases/tgv.py` with the library defaults would (unit box,
u = -cos(2 pi x) sin(2 pi y), v = sin(2 pi x) cos(2 pi y), Re = 100, rho_ref = 1, c_ref = 10 u_ref,
Tait EoS with gamma = 1, dt = 0.25 d_p / (c_ref + u_ref)) and then calls the library's own pieces
in the order of `jax_sph.simulate.simulate`: `WCSPH.forward_wrapper` (standard "SPH" solver,
density summation, no transport velocity), `partition.neighbor_list` (jaxmd_vmap backend, sparse
format, rebuilt every step as `neighbors.update` does with dr_threshold = 0) and `si_euler`.

Two changes from the library defaults, to run the benchmark's common workload: the cubic spline
("CSK"), and h = 1.2 d_p. `WCSPH` sets the kernel's h to its `dx` argument, so the solver is given
dx = 1.2 d_p while the particles, their masses and the time step use d_p.

One step of `si_euler` calls the solver's forward function once: one force evaluation per step.
The driver counts the calls while tracing to confirm it (the advance is traced exactly once).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nx", type=int, default=100, help="particles per side (N = nx^2)")
    ap.add_argument("--steps", type=int, default=100, help="steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported")
    ap.add_argument("--warmup", type=int, default=5, help="untimed steps after compiling")
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    ap.add_argument("--h-factor", type=float, default=1.2, help="h / d_p")
    args = ap.parse_args(argv)

    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from jax_sph import partition
    from jax_sph.eos import TaitEoS
    from jax_sph.integrator import si_euler
    from jax_sph.jax_md import space
    from jax_sph.jax_md.partition import Sparse
    from jax_sph.solver import WCSPH
    from jax_sph.utils import Tag, pos_init_cartesian_2d

    dim, dp = 2, 1.0 / args.nx
    viscosity, u_ref, rho_ref = 0.01, 1.0, 1.0  # library defaults: Re = 100 on the unit box
    c_ref = 10.0 * u_ref
    p_ref = rho_ref * c_ref**2  # gamma = 1
    dt = 0.25 * dp / (c_ref + u_ref)  # the library's CFL step (convective limit)
    box = np.array([1.0, 1.0])
    displacement_fn, shift_fn = space.periodic(side=box)
    eos = TaitEoS(p_ref, rho_ref, 0.0, 1.0)

    r = pos_init_cartesian_2d(box, dp)
    n = len(r)
    x, y = r[:, 0], r[:, 1]
    two_pi = 2.0 * jnp.pi
    u = jnp.stack([-jnp.cos(two_pi * x) * jnp.sin(two_pi * y),
                   jnp.sin(two_pi * x) * jnp.cos(two_pi * y)], -1)
    rho = jnp.full(n, rho_ref)
    state = {
        "r": r, "tag": jnp.full(n, Tag.FLUID, dtype=int), "u": u, "v": u,
        "dudt": jnp.zeros_like(u), "dvdt": jnp.zeros_like(u), "drhodt": jnp.zeros_like(rho),
        "rho": rho, "p": eos.p_fn(rho), "mass": jnp.full(n, rho_ref * dp**dim),
        "eta": jnp.full(n, viscosity), "dTdt": jnp.zeros_like(rho), "T": jnp.ones(n),
        "kappa": jnp.zeros(n), "Cp": jnp.zeros(n), "nw": jnp.zeros_like(r),
    }

    solver = WCSPH(
        displacement_fn, eos, lambda r: jnp.zeros_like(r), args.h_factor * dp, dim, dt, c_ref,
        3, "SPH", "CSK", False, False, 0.0, False, False, False,
    )
    forward = solver.forward_wrapper()
    calls = {"forward": 0}

    def counted_forward(st, nbrs):
        calls["forward"] += 1
        return forward(st, nbrs)

    neighbor_fn = partition.neighbor_list(
        displacement_fn, box, r_cutoff=solver._kernel_fn.cutoff, backend="jaxmd_vmap",
        capacity_multiplier=1.25, mask_self=False, format=Sparse, num_particles_max=n,
        num_partitions=1, pbc=np.array([True, True, True]),
    )
    neighbors = neighbor_fn.allocate(state["r"], num_particles=n)
    advance = jax.jit(si_euler(0.0, counted_forward, shift_fn, lambda s: s, None))

    t0 = time.perf_counter()
    state, neighbors = advance(0.0, state, neighbors)  # compile + initial accelerations
    traced_calls = calls["forward"]
    # The first steps' outputs differ in type from their inputs (fresh list, Python-float dt), so
    # the step is traced again: warm-up steps, not timed, until the traces stop and beyond.
    for _ in range(3 + args.warmup):
        state, neighbors = advance(dt, state, neighbors)
    jax.block_until_ready(state["u"])
    compile_s = time.perf_counter() - t0
    ke0 = float(0.5 * jnp.sum(state["mass"][:, None] * state["u"] ** 2))

    traces_before = calls["forward"]
    times, cpu, reallocs = [], [], 0
    for _ in range(args.repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(args.steps):  # the host loop of jax_sph.simulate, overflow check included
            state_, neighbors_ = advance(dt, state, neighbors)
            if neighbors_.did_buffer_overflow:
                reallocs += 1
                neighbors = neighbor_fn.allocate(state["r"], num_particles=n)
                state, neighbors = advance(dt, state, neighbors)
            else:
                state, neighbors = state_, neighbors_
        jax.block_until_ready(state["u"])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)

    t_end = args.repeats * args.steps * dt  # since ke0 (after the warm-up steps)
    ke = float(0.5 * jnp.sum(state["mass"][:, None] * state["u"] ** 2))
    decay = float(np.exp(-16.0 * np.pi**2 * viscosity * t_end))  # 2D TGV: KE ~ exp(-16 pi^2 nu t)
    per_step = float(np.median(times)) / args.steps
    from importlib.metadata import version

    print(json.dumps({
        "code": "jax-sph",
        "version": version("jax-sph"),
        "ok": bool(np.isfinite(ke)) and calls["forward"] == traces_before,
        "check_ok": bool(abs(ke / ke0 / decay - 1.0) < 0.05),
        "workload": f"2D periodic Taylor-Green box, Re = 100, {args.nx} x {args.nx} fluid",
        "n_particles": n,
        "kernel": "cubic spline (CSK)",
        "h_over_dp": args.h_factor,
        "integrator": "si_euler (semi-implicit Euler), neighbour list rebuilt every step",
        "solver": "WCSPH 'SPH' (Adami 2012 momentum, density summation, Tait gamma = 1, c = 10)",
        "force_evals_per_step": traced_calls,
        "force_evals_note": "forward() calls counted while tracing the jitted si_euler step",
        "dtype": str(state["u"].dtype),
        "threads": f"XLA CPU backend, {len(os.sched_getaffinity(0))} usable cores, "
                   f"CPU/wall {sum(cpu) / sum(times):.2f}",
        "cpu_over_wall": sum(cpu) / sum(times),
        "runtime": f"jax {jax.__version__}, python {sys.version.split()[0]}",
        "steps": args.steps,
        "repeats": args.repeats,
        "compile_s": compile_s,
        "traces_warmup": traces_before,
        "traces_timed": calls["forward"] - traces_before,
        "seconds_per_step": per_step,
        "seconds_per_step_all": [t / args.steps for t in times],
        "neighbour_reallocations": reallocs,
        "check": f"kinetic energy x{ke / ke0:.4f} over t = {t_end:.4g}; "
                 f"exp(-16 pi^2 nu t) = x{decay:.4f}",
    }))


if __name__ == "__main__":
    main()
