"""Why the gradient method's and the multi-fidelity search's 2D R_d differ (issue 28).

Both start from the lattice column's R_0 and run the same 2D stage there; they differ only in
the step to the answer. For the bulk loss the multi-fidelity answer is the root of the corrected
column, U_c(R) + (U_2D(R_0) - U_c(R_0)) = U_data, which it finds as the apex of a V through the
best three points of a 97-point log grid over [R_0 / 2, 2 R_0] (1.45 % steps); the gradient
method's is R_0 exp(-(U_2D - U_data) / (R_0 dU_2D/dR_d)). This script evaluates the corrected
column's root directly (Newton on the column's exact U_c(R), to 1e-9) and the column's own
slope, beside both answers, from the two calibrations' calibration.csv.

    python benchmarks/diagnostics/gradient_vs_multifidelity.py GRADIENT_DIR MULTIFIDELITY_DIR
"""

from __future__ import annotations

import csv
import os
import sys

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from calibration import corrected, data, losses  # noqa: E402
from calibration.ensemble import EnsembleSettings  # noqa: E402
from calibration.models import make_targets  # noqa: E402


def load(path):
    with open(os.path.join(path, "calibration.csv")) as f:
        return {r["test_id"]: r for r in csv.DictReader(f)}


def main(grad_dir, mf_dir):
    g, m = load(grad_dir), load(mf_dir)
    tests = list(g)
    profiles = data.reconstructions(tests)
    column = corrected.low_fidelity(EnsembleSettings(dp=float(g[tests[0]]["dp"])), profiles)
    w = losses.loss_weights("bulk")

    def u_col(p, r):
        ev = column.evaluate(np.asarray(r, float), make_targets([p], repeats=len(r)), w)
        return np.asarray(ev.metrics["U_model"], float)

    print(f"{'test':9s} {'R_0':>8s} {'dU_2D/dR':>9s} {'dU_c/dR':>9s} {'root':>8s} {'gradient':>9s}"
          f" {'multifid':>9s} {'grad-root %':>11s} {'mf-root %':>10s}   [R in mm, slopes 1/s]")
    for p in profiles:
        t = p.test_id
        r0 = float(g[t]["R_d_run"])
        u2d = float(g[t]["U_model"])
        offset = u2d - u_col(p, [r0])[0]
        h = 1e-4 * r0
        slope = float(np.diff(u_col(p, [r0 - h, r0 + h]))[0] / (2 * h))
        r = r0
        for _ in range(30):  # Newton on the corrected column's root
            uu = u_col(p, [r - h, r, r + h]) + offset
            d = (uu[2] - uu[0]) / (2 * h)
            step = -(uu[1] - p.bulk_velocity) / d
            r += step
            if abs(step) < 1e-12:
                break
        rg, rm = float(g[t]["R_d"]), float(m[t]["R_d"])
        print(f"{t:9s} {1e3 * r0:8.4f} {float(g[t]['dU_dRd']):9.3f} {slope:9.3f} {1e3 * r:8.4f}"
              f" {1e3 * rg:9.4f} {1e3 * rm:9.4f} {100 * (rg / r - 1):+11.3f}"
              f" {100 * (rm / r - 1):+10.3f}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
