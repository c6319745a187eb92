"""PySPH 1.0b2 on its 2D periodic Taylor-Green example: step throughput, one JSON line on stdout.

Run by `benchmarks/peers.py` with the python of PySPH's own virtual environment:

    OMP_NUM_THREADS=2 python pysph_tgv.py --nx 100 --steps 100 --repeats 3 --openmp

It sets up PySPH's own example application, `pysph.examples.taylor_green.TaylorGreen` (unit box,
Re = 100, c0 = 10 U), with its command-line options `--scheme wcsph` (`WCSPHScheme`: Tait EoS
with gamma = 7, continuity equation, momentum equation with alpha = beta = 0, laminar viscosity,
XSPH), `--kernel CubicSpline` and `--hdx 1.2`, so the example is not changed, only configured.
`--openmp` (compyle's option, passed through) turns on OpenMP code generation.

`Application.setup` generates and compiles the Cython extension (cached in ~/.pysph between
runs); then `Solver.solve` runs a few warm-up steps (with the PEC integrator's initial
acceleration), and the timed repeats call the solver's own per-step sequence
(`integrator.step`, time and counter update) `--steps` times each. The calls of the acceleration
evaluator's `compute` are counted during the timed steps: the force evaluations per step.
The process's CPU time over the wall time of the timed steps shows how many cores it kept busy.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nx", type=int, default=100, help="particles per side (N = nx^2)")
    ap.add_argument("--steps", type=int, default=100,
                    help="steps per timed repeat (this scheme stays accurate to t ~ 0.09, "
                         "about 330 steps at nx = 100; later the kinetic energy falls away)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported")
    ap.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    ap.add_argument("--hdx", type=float, default=1.2, help="h / d_p")
    ap.add_argument("--openmp", action="store_true", help="OpenMP code generation")
    args = ap.parse_args(argv)

    import numpy as np
    from compyle.config import get_config
    from pysph.examples.taylor_green import TaylorGreen

    out = tempfile.mkdtemp(prefix="pysph_tgv_")
    app = TaylorGreen(fname="tgv_bench", output_dir=out)
    t0 = time.perf_counter()
    app.setup([
        "--nx", str(args.nx), "--scheme", "wcsph", "--kernel", "CubicSpline",
        "--hdx", str(args.hdx), "--disable-output", "-q", "--directory", out,
    ] + (["--openmp"] if args.openmp else []))
    setup_s = time.perf_counter() - t0
    solver = app.solver
    integrator = solver.integrator
    a_eval = integrator.acceleration_evals[0]
    counts = {"compute": 0}
    compute = a_eval.compute

    def counted_compute(t, dt):
        counts["compute"] += 1
        return compute(t, dt)

    a_eval.compute = counted_compute  # the Python-side evaluator the integrator calls

    solver.max_steps = args.warmup
    t0 = time.perf_counter()
    solver.solve(show_progress=False)  # initial acceleration + warm-up steps
    warm_s = time.perf_counter() - t0
    fluid = app.particles[0]

    def kinetic_energy():
        n = fluid.num_real_particles  # the periodic ghosts follow the real particles
        return float(0.5 * np.sum(fluid.m[:n] * (fluid.u[:n] ** 2 + fluid.v[:n] ** 2)))

    ke0 = kinetic_energy()
    t_start = solver.t

    counts["compute"] = 0
    times, cpu = [], []
    for _ in range(args.repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(args.steps):  # Solver.solve's per-step sequence at a fixed dt
            integrator.step(solver.t, solver.dt)
            solver.t += solver.dt
            solver.count += 1
            solver.update_particle_time()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    evals = counts["compute"] / (args.repeats * args.steps)

    ke = kinetic_energy()
    elapsed = solver.t - t_start
    nu = 1.0 / 100.0
    decay = float(np.exp(-16.0 * np.pi**2 * nu * elapsed))  # 2D TGV: KE ~ exp(-16 pi^2 nu t)
    from importlib.metadata import version

    cfg = get_config()
    omp = bool(cfg.use_openmp)
    busy = float(np.sum(cpu) / np.sum(times))
    print(json.dumps({
        "code": "PySPH",
        "version": version("pysph"),
        "ok": bool(np.isfinite(ke)),
        "check_ok": bool(abs(ke / ke0 / decay - 1.0) < 0.05),
        "workload": f"2D periodic Taylor-Green box, Re = 100, {args.nx} x {args.nx} fluid",
        "n_particles": int(fluid.num_real_particles),  # without the periodic ghosts
        "kernel": f"cubic spline ({type(solver.kernel).__name__})",
        "h_over_dp": args.hdx,
        "integrator": f"{type(integrator).__name__} (predict-evaluate-correct), "
                      f"NNPS '{app.options.nnps}' (linked list) updated before each evaluation, "
                      "periodic ghosts each stage",
        "solver": "WCSPHScheme (continuity, Tait gamma = 7, c0 = 10, alpha = beta = 0, "
                  "laminar viscosity, XSPH)",
        "force_evals_per_step": evals,
        "force_evals_note": "AccelerationEval.compute calls counted during the timed steps",
        "dtype": str(fluid.u.dtype),
        "threads": (f"OpenMP on, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
                    f"CPU/wall {busy:.2f}" if omp else f"OpenMP off (serial), CPU/wall {busy:.2f}"),
        "openmp": omp,
        "cpu_over_wall": busy,
        "runtime": f"compyle {version('compyle')}, cython {version('cython')}, "
                   f"python {sys.version.split()[0]}",
        "steps": args.steps,
        "repeats": args.repeats,
        "compile_s": setup_s,
        "warmup_s": warm_s,
        "seconds_per_step": float(np.median(times)) / args.steps,
        "seconds_per_step_all": [t / args.steps for t in times],
        "check": f"kinetic energy x{ke / ke0:.4f} over t = {elapsed:.4g}; "
                 f"exp(-16 pi^2 nu t) = x{decay:.4f}",
    }))


if __name__ == "__main__":
    main()
