"""jaxsph on a periodic Poiseuille box (or the periodic channel): step throughput, one JSON line.

Run by `benchmarks/peers.py` with the project's own python, one process per case so that each
can choose its float precision:

    python benchmarks/peers_drivers/jaxsph_box.py --scene poiseuille --dtype float32

Scenes (`jaxsph.scenes`), both periodic in x with three rows of dummy wall particles per wall:
- poiseuille: plane Poiseuille start-up between two walls, 99 fluid rows (D = 100 d_p,
  d_p = 0.5 mm) x 95 columns, body force f = 1 m/s^2, nu = 1e-6 m^2/s, laminar viscosity only
  (no turbulence closure, no drag): the plain weakly compressible workload of the comparison.
- channel: the project's open channel of `benchmarks/step_throughput.py` (H = 50 mm,
  d_p = 2 mm, mixing length and roughness drag on, u0 = 0.5 m/s), for context.

Timing as in `benchmarks/step_throughput.py`: compile and one warm-up chunk excluded, then
`--chunks` chunks of `--blocks` x 30 steps, `--repeats` times, median. The rates functions are
wrapped to count their calls while the chunk is traced: the force evaluations per step (2 for the
predictor-corrector; 1 for a leapfrog, plus 1 per chunk for its starting rates).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository, if not installed


def revision() -> str:
    """The checkout's commit, '-dirty' when its tracked files have uncommitted changes."""
    res = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                         text=True, cwd=Path(__file__).resolve().parent)
    return res.stdout.strip() or "unknown"


def build_scene(name, dtype, cfg_kw):
    import numpy as np

    import jaxsph

    if name == "poiseuille":
        dp = 0.0005
        return jaxsph.poiseuille(width=100 * dp, dp=dp, length=95 * dp, body_force=1.0, nu=1.0e-6,
                                 dtype=dtype, **cfg_kw)
    if name == "channel":
        dp, depth = 0.002, 0.05
        rows = int(round(depth / dp)) + 3
        return jaxsph.channel(depth=depth, slope=0.004, rd=0.012, dp=dp,
                              length=round(10000 / rows) * dp,
                              velocity=lambda z: 0.5 * np.ones_like(z),
                              turbulence="mixing-length", drag=True, dtype=dtype,
                              **{"scheme": "k17", **cfg_kw})
    raise ValueError(f"unknown scene {name!r}; expected one of 'poiseuille', 'channel'")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="poiseuille", help="poiseuille or channel")
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    ap.add_argument("--integrator", default=None,
                    help="Config.integrator, where this version of jaxsph has the field")
    ap.add_argument("--blocks", type=int, default=1, help="blocks of 30 steps per chunk")
    ap.add_argument("--chunks", type=int, default=2, help="chunks per timed repeat")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported")
    args = ap.parse_args(argv)

    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import jaxsph.integrate
    from benchmarks.step_throughput import clean_warm_chunk
    from jaxsph import status
    from jaxsph.integrate import init_carry
    from jaxsph.state import Config

    cfg_kw = {}
    if args.integrator is not None:
        if "integrator" not in {f.name for f in dataclasses.fields(Config)}:
            raise SystemExit(f"this jaxsph's Config has no integrator field; cannot run "
                             f"{args.integrator!r}")
        cfg_kw["integrator"] = args.integrator
    scene = build_scene(args.scene, getattr(jnp, args.dtype), cfg_kw)

    # Count the rate evaluations while the chunk is traced: wrap every rates function that
    # jaxsph.integrate takes from jaxsph.physics.rates (compute_rates, and drift_rates where the
    # leapfrog has one), and tell the calls made by the step function itself from the others.
    from jaxsph.physics import rates as rates_mod

    calls = {"step": 0, "other": 0}
    step_code = jaxsph.integrate.make_step(scene.cfg).__code__

    def counting(fn):
        def counted(*a, **k):
            calls["step" if sys._getframe(1).f_code is step_code else "other"] += 1
            return fn(*a, **k)

        return counted

    for name, fn in list(vars(jaxsph.integrate).items()):
        if getattr(fn, "__module__", None) == rates_mod.__name__ and name.endswith("_rates"):
            setattr(jaxsph.integrate, name, counting(fn))  # looked up when the step is traced

    cfg, params = scene.cfg, scene.params
    carry0 = init_carry(scene.state, scene.tags, params, 1.0e6)
    t0 = time.perf_counter()
    fn, warm, cfg, _ = clean_warm_chunk(cfg, args.blocks, carry0, params,
                                        before_attempt=lambda: calls.update(step=0, other=0))
    compile_s = time.perf_counter() - t0
    # The chunk traces its step body once: the calls made by the step function while tracing are
    # its evaluations per step; any other call (the leapfrog's F^n at a chunk's start) runs once
    # per chunk.
    steps_per_chunk = args.blocks * cfg.shepard_every
    evals = calls["step"] + calls["other"] / steps_per_chunk
    times, cpu = [], []
    for _ in range(args.repeats):
        carry, elapsed = warm, [warm.elapsed]
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(args.chunks):
            carry = fn(carry, params)
            elapsed.append(carry.elapsed)
        jax.block_until_ready(carry.state)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if int(carry.flags) or int(carry.steps) != steps_per_chunk:
            raise RuntimeError(f"timed chunk was not clean: {status.describe(int(carry.flags))}")
    per_step = float(np.median(times)) / (args.chunks * steps_per_chunk)

    st, tags = carry.state, scene.tags
    fluid = np.asarray((tags.kind == 0) & tags.active)
    u = np.asarray(st.vel[:, 0])[fluid]
    t_run = float(sum(np.asarray(e) for e in elapsed))  # from rest: warm-up + one repeat
    if args.scene == "poiseuille":
        # start-up from rest: away from the walls u = f t until viscosity reaches the centre
        z = np.asarray(st.pos[:, 1])[fluid]
        core = np.abs(z - 0.5 * float(params.depth)) < 0.25 * float(params.depth)
        check = (f"core u = {u[core].mean():.4e} m/s after t = {t_run:.4e} s; f t = "
                 f"{1.0 * t_run:.4e} m/s")
        check_ok = abs(u[core].mean() / t_run - 1.0) < 0.05
    else:
        check = f"mean fluid u = {u.mean():.4f} m/s (from 0.5) after t = {t_run:.4e} s"
        check_ok = abs(u.mean() / 0.5 - 1.0) < 0.05
    integ = getattr(cfg, "integrator", "predictor-corrector")
    print(json.dumps({
        "code": "jaxsph",
        "version": "repository " + revision(),
        "ok": bool(np.all(np.isfinite(u))),
        "check_ok": bool(check_ok),
        "workload": (f"2D periodic Poiseuille box, {int(fluid.sum())} fluid + "
                     f"{scene.n_particles - int(fluid.sum())} wall particles, laminar"
                     if args.scene == "poiseuille" else
                     f"2D periodic open channel, {int(fluid.sum())} fluid + "
                     f"{scene.n_particles - int(fluid.sum())} bed particles, mixing length + drag"),
        "scene": args.scene,
        "n_particles": scene.n_particles,
        "kernel": "cubic spline (Monaghan & Lattanzio 1985)",
        "h_over_dp": cfg.h_factor,
        "integrator": (f"{integ}, CFL step, list (skin {cfg.skin} d_p, width "
                       f"{cfg.max_neighbors}) rebuilt every {cfg.rebuild_every} steps, Shepard "
                       f"every {cfg.shepard_every}"),
        "solver": f"continuity + Tait EoS (c0 = {cfg.sound_speed} m/s), laminar viscosity"
                  + (", mixing length, drag" if args.scene == "channel" else ""),
        "force_evals_per_step": evals,
        "force_evals_note": (f"rate evaluations counted while tracing: {calls['step']} in the "
                             f"step, {calls['other']} per chunk of {steps_per_chunk} steps"),
        "dtype": str(st.pos.dtype),
        "threads": f"XLA CPU backend, {len(os.sched_getaffinity(0))} usable cores, "
                   f"CPU/wall {sum(cpu) / sum(times):.2f}",
        "cpu_over_wall": sum(cpu) / sum(times),
        "runtime": f"jax {jax.__version__}, python {sys.version.split()[0]}",
        "steps": args.chunks * steps_per_chunk,
        "repeats": args.repeats,
        "compile_s": compile_s,
        "seconds_per_step": per_step,
        "seconds_per_step_all": [t / (args.chunks * steps_per_chunk) for t in times],
        "check": check,
    }))


if __name__ == "__main__":
    main()
