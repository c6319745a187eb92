"""A real 2D calibration of one flume test: the particle solver at several R_d, one vmapped batch.

    python benchmarks/rd_sweep_2d.py --test S002H60 --dp 0.005 --rds 0.003,0.0055,0.008,0.01038 \
        --time 40 --window 5
    python benchmarks/rd_sweep_2d.py --test S002H60 --dp 0.005 --rds 0.01038 --members 6 \
        --perturb 1e-3 --time 40 --window 5 --tag _ensemble     # realisation spread of U

`speed_accuracy.py` linearises the calibrated R_d of a 2D run with the lattice column's dU/dR_d.
That is only good near the column's answer, and the 2D runs end far from it. This script runs the
2D periodic channel (leapfrog, C = 1, L = 2H, from each R_d's lattice column profile, as the study
does) at every R_d given, takes U over the last window, and interpolates the R_d at which U meets
the measured bulk velocity (nothing is extrapolated: if the measured U is outside the swept range
it says so). With --members and --perturb, each R_d is run as an ensemble of realisations that
differ only by a tiny initial position noise: the late 2D flow is chaotic, so one run's U is one
sample, and the spread says how far one sample is from the ensemble mean. Writes
rd_sweep_<test>_<dp><tag>.csv under --out.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from common import write_rows  # benchmarks/common.py
from speed_accuracy import _cpu_s, _run_2d  # the study's 2D runs, reused

from jaxsph.cases import calibrated_rd
from jaxsph.runner import ChannelSpec


def calibrated_from_sweep(rds, us, u_target):
    """R_d where the swept U(R_d) crosses u_target (linear between the bracketing points), or
    nan when the target lies outside the swept U (U falls with R_d: more drag, slower flow)."""
    rds, us = np.asarray(rds, float), np.asarray(us, float)
    order = np.argsort(rds)
    rds, us = rds[order], us[order]
    for a in range(len(rds) - 1):
        lo, hi = sorted((us[a], us[a + 1]))
        if lo <= u_target <= hi and us[a] != us[a + 1]:
            return float(rds[a] + (u_target - us[a]) * (rds[a + 1] - rds[a]) / (us[a + 1] - us[a]))
    return float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--test", default="S002H60")
    ap.add_argument("--dp", type=float, default=0.005)
    ap.add_argument("--rds", default="0.002,0.006,0.010,0.014", help="R_d values [m]")
    ap.add_argument("--time", type=float, default=40.0)
    ap.add_argument("--window", type=float, default=5.0)
    ap.add_argument("--length", type=float, default=2.0, help="L / H")
    ap.add_argument("--integrator", default="leapfrog")
    ap.add_argument("--cfl", type=float, default=1.0)
    ap.add_argument("--members", type=int, default=1,
                    help="realisations per R_d (> 1: an ensemble, see --perturb)")
    ap.add_argument("--perturb", type=float, default=0.0,
                    help="initial position noise of the fluid particles in units of d_p")
    ap.add_argument("--tag", default="", help="added to the output file's name")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    if args.members > 1 and not args.perturb > 0:
        ap.error("identical members give identical runs: give --perturb, e.g. 1e-3")
    rds = [float(v) for v in args.rds.split(",") for _ in range(args.members)]
    specs = [ChannelSpec.from_case(args.test, rd=r) for r in rds]
    cpu0, t0 = _cpu_s(), time.perf_counter()
    res = _run_2d("2d-periodic", specs, args.dp, args.time, args.window, args.length,
                  args.integrator, args.cfl, perturb=args.perturb)
    cpu, wall = _cpu_s() - cpu0, time.perf_counter() - t0
    u_data = specs[0].bulk_velocity
    rows = []
    for rd, r in zip(rds, res, strict=True):
        rows.append({"test_id": args.test, "dp": args.dp, "rd": rd, "perturb": args.perturb,
                     "sim_time": args.time,
                     "scheme": f"{args.integrator} C={args.cfl:g}", "length_over_h": args.length,
                     "U_model": r["U_model"], "U_data": u_data,
                     "U_rel_error": (r["U_model"] - u_data) / u_data,
                     "steady": r["steady"], "status": r["status"],
                     "cpu_s_batch": cpu, "wall_s_batch": wall})
        print(f"R_d = {1e3 * rd:5.1f} mm: U = {r['U_model']:.4f} m/s"
              f" ({100 * rows[-1]['U_rel_error']:+.1f} % against the measured {u_data:.4f}),"
              f" steady {rows[-1]['steady']}, {r['status']}", flush=True)
    u_rd = {}  # the ensemble mean of each R_d
    for q in rows:
        u_rd.setdefault(q["rd"], []).append(q["U_model"])
    for rd, us in u_rd.items():
        if len(us) > 1:
            print(f"R_d = {1e3 * rd:5.1f} mm: {len(us)} realisations, U = {np.mean(us):.4f}"
                  f" +- {np.std(us, ddof=1):.4f} m/s (std), range {min(us):.4f} to"
                  f" {max(us):.4f}")
    rd_2d = calibrated_from_sweep(list(u_rd), [np.mean(v) for v in u_rd.values()], u_data)
    rd_col = calibrated_rd(args.test)
    for q in rows:
        q["rd_cal_2d"], q["rd_cal_column"] = rd_2d, rd_col
    name = f"rd_sweep_{args.test}_{1e3 * args.dp:g}mm{args.tag}.csv"
    path = write_rows(os.path.join(args.out, name), rows)
    where = (f"R_d = {1e3 * rd_2d:.2f} mm" if np.isfinite(rd_2d) else
             f"none in {1e3 * min(rds):g} to {1e3 * max(rds):g} mm (the measured U is outside"
             " the swept U)")
    print(f"2D calibration at d_p = {1e3 * args.dp:g} mm: {where}; the column's (shipped):"
          f" {1e3 * rd_col:.2f} mm; {cpu:.0f} CPU-s, {wall:.0f} s wall; wrote {path}")


if __name__ == "__main__":
    main()
