"""The 2D calibration's multi-fidelity search against a plain 2D sweep on the same tests (issue 14).

    python benchmarks/calibrate_2d.py --tests S004H40 S003H50 S002H60
    # -> results/calibrate_2d_compare.csv

Both calibrate R_d with the 2D particle solver (`calibration.calibrate2d`; d_p = 4 mm, 3
members, 30 s runs from the column start averaged over the last 5 s, 10 particle columns):
- the search: the mirrored lattice column corrected by 2D stages until R_d moves by < 2 %;
- the sweep: one 2D stage at 0.6, 0.8, 1, 1.25 and 1.5 times the column's R_d, answer the
  parabola vertex through the best point and its neighbours.
Reported per test and method: R_d, the velocity MAE and U of the 2D run(s) at (or next to) the
answer, the 2D stages and member-seconds of flow run, and the wall and CPU time of the method.
"""

from __future__ import annotations

import argparse
import os
import time

from common import write_rows  # benchmarks/common.py

from calibration import calibrate2d, corrected, data, fit
from calibration.ensemble import EnsembleSettings

HERE = os.path.dirname(os.path.abspath(__file__))
CSV = os.path.join(HERE, "results", "calibrate_2d_compare.csv")


def main(argv=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tests", nargs="+", default=["S004H40", "S003H50", "S002H60"])
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--time", type=float, default=30.0)
    ap.add_argument("--workdir", default="calibrate_2d_runs", help="checkpoints (resumable)")
    ap.add_argument("--methods", nargs="+", default=["multifidelity", "sweep"],
                    choices=["multifidelity", "sweep"],
                    help="(the search's rows of the same tests are also in the calibration.csv"
                         " of `jaxsph calibrate --model sph`, whose batch holds them)")
    args = ap.parse_args(argv)
    profiles = data.reconstructions(args.tests)
    settings = EnsembleSettings(dp=args.dp, duration=args.time)
    column = corrected.low_fidelity(settings, profiles)
    col = fit.sweep(column, profiles)
    rd0 = [c.rd for c in col]
    rows = []
    for method in args.methods:
        wall, cpu = time.perf_counter(), time.process_time()
        wd = os.path.join(args.workdir, method)
        if method == "sweep":
            res = calibrate2d.sweep2d(profiles, settings, workdir=wd, rd0=rd0)
        else:
            res = calibrate2d.search(profiles, settings, workdir=wd, rd0=rd0)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        for r, c in zip(res, col, strict=True):
            rows.append({"test_id": r.profile.test_id, "method": method, "dp": args.dp,
                         "R_d_column": c.rd, "R_d": r.rd, "R_d_lo": r.extra["R_d_lo"],
                         "R_d_hi": r.extra["R_d_hi"], "mae_u": r.metrics["mae_u"],
                         "U_model": r.metrics["U_model"], "U_spread": r.extra["U_spread"],
                         "U_data": r.metrics["U_data"], "stages": r.extra["stages"],
                         "member_seconds": r.extra["sim_time"], "wall_s": wall, "cpu_s": cpu,
                         "note": r.note})
            print(f"{method:>13} {r.profile.test_id}: R_d = {1e3 * r.rd:.3f} mm (column"
                  f" {1e3 * c.rd:.3f}), MAE {r.metrics['mae_u']:.4f} m/s, U"
                  f" {r.metrics['U_model']:.4f}, {r.extra['sim_time']:.0f} member-s;"
                  f" wall {wall:.0f} s, CPU {cpu:.0f} s", flush=True)
    write_rows(CSV if args.methods == ["multifidelity", "sweep"] else
               CSV.replace(".csv", f"_{'_'.join(args.methods)}.csv"), rows)


if __name__ == "__main__":
    main()
