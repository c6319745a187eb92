"""A 2D sweep of R_d for one flume test: the particle solver at several R_d, as ensembles.

    python benchmarks/rd_sweep_2d.py --test S002H60 --dp 0.005 --rds 0.003,0.0055,0.008,0.01038 \
        --time 40 --window 5 --scheme k17 --length 2
    python benchmarks/rd_sweep_2d.py --test S002H60 --dp 0.005 --rds 0.01038 --members 6 \
        --perturb 1e-3 --time 40 --window 5 --tag _ensemble     # realisation spread of U

Runs the 2D periodic channel (leapfrog, C = 1, from each R_d's lattice column profile) at every
R_d given, as `--members` realisations that differ by an initial displacement of `--perturb` d_p
(`calibration.ensemble.run_ensemble`, the 2D calibration's own runner), takes U over the last
window, and interpolates the R_d at which the members' mean U meets the measured bulk velocity
(nothing is extrapolated: if the measured U is outside the swept range it says so). Writes
rd_sweep_<test>_<dp><tag>.csv under --out. The multi-fidelity calibration of issue 14
(`jaxsph calibrate --model sph`, benchmarks/calibrate_2d.py) replaces this for calibrating.

The recorded results/rd_sweep_S002H60_5mm*.csv were made by this script's earlier version
(commit 7f715f4 and before: the k17 scheme, L = 2 H, a Gaussian displacement of perturb d_p),
with the reference study's scheme; they are the k17 record of docs/results.md.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from common import write_rows  # benchmarks/common.py

from calibration.ensemble import EnsembleSettings, run_ensemble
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
    ap.add_argument("--length", type=float, default=None,
                    help="L / H (default: 10 particle columns, as the 2D calibration)")
    ap.add_argument("--scheme", default="consistent", choices=["consistent", "k17"])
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
    values = [float(v) for v in args.rds.split(",")]
    specs = [ChannelSpec.from_case(args.test, rd=r) for r in values]
    settings = EnsembleSettings(dp=args.dp, duration=args.time, window=args.window,
                                members=args.members, noise=args.perturb,
                                columns=None if args.length else 10,
                                length_over_h=args.length or 2.0, integrator=args.integrator,
                                cfl=args.cfl, scheme=args.scheme, buckets=1)
    cpu0, t0 = time.process_time(), time.perf_counter()
    res = run_ensemble(specs, settings, label=args.test)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - t0
    u_data = specs[0].bulk_velocity
    rows, rds = [], []
    for i, rd in enumerate(values):
        for k in range(args.members):
            u = float(res.bulk[i, k])
            rds.append(rd)
            rows.append({"test_id": args.test, "dp": args.dp, "rd": rd, "perturb": args.perturb,
                         "sim_time": args.time, "scheme": f"{args.scheme}, {args.integrator}"
                         f" C={args.cfl:g}", "length": settings.length(specs[0].depth),
                         "U_model": u, "U_data": u_data, "U_rel_error": (u - u_data) / u_data,
                         "steady": bool(abs(res.drift[i, k]) < 0.02), "status": res.status_of(i, k),
                         "cpu_s_batch": cpu, "wall_s_batch": wall})
    for r in rows:
        print(f"R_d = {1e3 * r['rd']:5.1f} mm: U = {r['U_model']:.4f} m/s"
              f" ({100 * r['U_rel_error']:+.1f} % against the measured {u_data:.4f}),"
              f" steady {r['steady']}, {r['status']}", flush=True)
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
