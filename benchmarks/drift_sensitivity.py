"""How much the 2D channel's slow-down depends on numerics: integrator, C, Shepard interval.

    python benchmarks/drift_sensitivity.py --test S002H60 --dp 0.005 --time 10

Runs the same 2D periodic channel (L = 2H, from the lattice column's steady profile at the shipped
R_d) with each (integrator, Courant number, steps between Shepard filters) given in --runs, and
records the depth-mean velocity at t = 1, 2, 4, 6, 8 and 10 s (the chunk nearest each). If the
slow-down away from the column's state were physics resolved by the particles, it would not
depend on these; writes drift_sensitivity_<test>.csv under --out.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from common import write_rows  # benchmarks/common.py

from jaxsph import diagnostics
from jaxsph.cases import calibrated_rd
from jaxsph.runner import ChannelSpec, initial_velocity
from jaxsph.scenes import channel
from jaxsph.simulate import simulate

RUNS = ("predictor-corrector:0.25:30,leapfrog:0.25:30,leapfrog:1:30,leapfrog:0.25:120,"
        "predictor-corrector:0.25:120,leapfrog:0.25:3000")
TIMES = (1, 2, 4, 6, 8, 10)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test", default="S002H60")
    ap.add_argument("--dp", type=float, default=0.005)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--runs", default=RUNS, help="integrator:C:shepard_every,...")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    spec = ChannelSpec.from_case(args.test, rd=calibrated_rd(args.test))
    vel = initial_velocity(spec, "column", dp=args.dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    rows = []
    for run in args.runs.split(","):
        integ, cfl, shep = run.split(":")
        scene = channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=args.dp,
                        length=2 * spec.depth, velocity=vel, integrator=integ, cfl=float(cfl),
                        shepard_every=int(shep), scheme="k17")
        log = []

        def on_chunk(info, log=log):
            log.append((float(info["time"]), float(diagnostics.depth_mean_velocity(
                info["carry"].state, info["carry"].tags))))

        t0 = time.perf_counter()
        blocks = max(1, 240 // int(shep))  # chunks of about 240 steps
        res = simulate(scene, duration=args.time, callback=on_chunk, blocks_per_chunk=blocks)
        t, u = np.array(log).T
        row = {"integrator": integ, "cfl": float(cfl), "shepard_every": int(shep),
               "steps": int(res.steps), "flags": int(res.flags),
               "wall_s": time.perf_counter() - t0}
        row.update({f"U_{x}s": float(u[np.argmin(np.abs(t - x))]) for x in TIMES
                    if x <= args.time + 1e-9})
        rows.append(row)
        print(row, flush=True)
    print("wrote", write_rows(os.path.join(args.out, f"drift_sensitivity_{args.test}.csv"), rows))


if __name__ == "__main__":
    main()
