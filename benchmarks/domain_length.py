"""Does the 2D solver's uniform flow depend on the periodic channel's length? (issue 14)

    python benchmarks/domain_length.py --time 30      # results/domain_length.txt

Hypothesis: with the consistent scheme the steady U of a periodic channel does not depend on its
length L down to 10 particle columns, so the 2D calibration can run L = 10 d_p instead of 2 H
(3.6 times fewer particles over the twelve tests at 4 mm). Refuted if U differs by more than
0.5 % between lengths. Members (one vmapped batch, d_p = 4 mm, leapfrog C = 1, column start at
the shipped calibrated R_d): S002H60 at 30 (= 2 H), 15 and 10 columns with the ensembles' 0.01 d_p
initial displacement, and at 30 and 10 columns from a 0.3 d_p disordered start; S004H40 at 20
(= 2 H) and 10 columns. Prints the mean velocity of each member once a simulated second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from jaxsph.batch import stack
from jaxsph.cases import calibrated_rd
from jaxsph.runner import ChannelSpec, initial_velocity
from jaxsph.scenes import channel
from jaxsph.simulate import simulate
from jaxsph.state import FLUID

DP = 0.004
MEMBERS = [("S002H60", 30, 0.01), ("S002H60", 15, 0.01), ("S002H60", 10, 0.01),
           ("S002H60", 30, 0.3), ("S002H60", 10, 0.3), ("S004H40", 20, 0.01),
           ("S004H40", 10, 0.01)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--time", type=float, default=30.0)
    args = ap.parse_args(argv)
    lmax = max(n for _, n, _ in MEMBERS) * DP
    scenes = []
    for case, ncol, jitter in MEMBERS:
        rd = calibrated_rd(case)
        spec = ChannelSpec.from_case(case, rd=rd)
        vel = initial_velocity(spec, "column", dp=DP, sphere_diameter=0.024,
                               turbulence="mixing-length")
        scenes.append(channel(depth=spec.depth, slope=spec.slope, rd=rd, dp=DP,
                              length=ncol * DP, velocity=vel, length_max=lmax, depth_max=0.06,
                              jitter=jitter, seed=1, integrator="leapfrog", cfl=1.0))
    batch = stack(scenes)
    print("members (test, columns, initial displacement / d_p):", MEMBERS, flush=True)

    def on_chunk(info):
        c = info["carry"]
        kind, act, vel = map(np.asarray, (c.tags.kind, c.tags.active, c.state.vel))
        us = [float(vel[i][(kind[i] == FLUID) & act[i], 0].mean()) for i in range(len(MEMBERS))]
        t = float(np.atleast_1d(info["time"])[0])
        print(f"t {t:6.2f} wall {info['wall']:6.0f} " + " ".join(f"{u:.5f}" for u in us),
              flush=True)

    blocks = max(1, int(round(1.0 / (1.2 * DP / 16.5) / batch.cfg.shepard_every)))
    cpu = time.process_time()
    simulate(batch, duration=args.time, callback=on_chunk, blocks_per_chunk=blocks)
    print("cpu", time.process_time() - cpu)


if __name__ == "__main__":
    main()
