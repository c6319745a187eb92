"""Why does a lower c_0 slow the 2D flow? Two hypotheses, one cheap run each (issue 27).

    python benchmarks/diagnostics/sound_speed_bias.py [--test S002H60] [--time 16]

Measured first (benchmarks/calibration_cost.py): at d_p = 4 mm the 2D stage's U falls by
0.30 % at c_0 = 8 and 0.87 % at c_0 = 5 against 16 m/s, the same at C = 0.5 as at C = 1 (so not
the time step) and in proportion to 1/c_0^2.

- H1 (compression): the hydrostatic density rho_0 (1 + g_n (z_s - z) / c_0^2) of the weakly
  compressible fluid shortens the column of fixed mass by about g_n D / (2 c_0^2) of its depth;
  the flow is shallower, so slower. Refuted if the rows' mean elevations do not sink by that.
- H2 (the pressure's only role is hydrostatic): in a uniform flow the bed-normal gravity g_n
  only sets the hydrostatic pressure; with g_n / 4 (the bed-normal body force reduced, the
  start's hydrostatic density with it; the streamwise driving g sin(theta) unchanged) the
  compression at c_0 = 8 is that of c_0 = 16. Refuted if U at c_0 = 8 with g_n / 4 is not
  within 0.05 % of U at 16 with g_n.

Each run: one channel (10 columns, the lattice column's start at the recorded calibration's
R_d_run), leapfrog C = 1, float32, U = the fluid particles' mean velocity over the last 4 s,
its asymptote by `ensemble.asymptote`, and the rows' mean elevations against c_0 = 16's.
Output: results/sound_speed_bias.txt.
"""

from __future__ import annotations

import argparse
import csv
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
RECORD = os.path.join(HERE, "..", "results", "calibration_2d_4mm_crest", "calibration.csv")


def run_one(spec, c0, gn_factor, duration, window, cfl=1.0):
    from calibration import ensemble
    from calibration.ensemble import EnsembleSettings, RowObserver, row_profile
    from jaxsph import row_count
    from jaxsph.diagnostics import depth_mean_velocity
    from jaxsph.simulate import simulate

    # the bed-normal gravity x gn_factor through the scene's own option: the compression of a
    # sound speed c = c_0 / sqrt(gn_factor) (`ensemble.normal_gravity_of`)
    c = None if gn_factor == 1.0 else c0 / np.sqrt(gn_factor)
    s = EnsembleSettings(dp=0.004, sound_speed=c0, duration=duration, window=window, cfl=cfl,
                         compression_sound_speed=c)
    vel = ensemble.buckets.column_start(spec, s, 0.024)
    scene = ensemble.buckets.member_scene(spec, 0, s, s.length(spec.depth), spec.model_depth,
                                          vel, 0.024, c0)
    obs = RowObserver(n_bins=row_count(spec.model_depth, 0.004) + 1, dp=0.004, offset=0.5,
                      window=window)
    series = {"t": [], "u": []}

    def cb(info):
        series["t"].append(float(np.asarray(info["time"])))
        series["u"].append(float(np.asarray(depth_mean_velocity(info["carry"].state,
                                                                 info["carry"].tags))))

    dt_est = cfl * 1.2 * 0.004 / (c0 + 1.0)
    blocks = max(1, int(round(0.5 / dt_est / scene.cfg.shepard_every)))
    res = simulate(scene, duration=duration, observer=obs, callback=cb, blocks_per_chunk=blocks)
    t, u = np.array(series["t"]), np.array(series["u"])
    mean = float(u[t > t[-1] - window + 1e-9].mean())
    corr, err, tau = ensemble.asymptote(t, u, window)
    prof = row_profile({k: np.asarray(v) for k, v in res.accum.items() if k != "window"})
    u_max = float(np.max(np.abs(vel(np.linspace(0.0, spec.model_depth, 201)))))
    return {"U": mean, "U_inf": mean * (1 + corr), "err": err, "tau": tau, "z": prof["z"],
            "u_max": u_max, "steps": int(np.asarray(res.steps))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--test", default="S002H60")
    ap.add_argument("--time", type=float, default=16.0)
    ap.add_argument("--window", type=float, default=4.0)
    ap.add_argument("--runs", default="16:1,8:1,8:0.25,5:0.25",
                    help="c_0:g_n factor[:C] triples, the first the reference")
    ap.add_argument("--out", default="sound_speed_bias.txt")
    args = ap.parse_args(argv)
    from jaxsph.runner import ChannelSpec

    with open(RECORD) as f:
        rec = {r["test_id"]: r for r in csv.DictReader(f)}
    spec = ChannelSpec.from_case(args.test, rd=float(rec[args.test]["R_d_run"]))
    runs = {}
    lines = [f"{args.test}, R_d = {1e3 * spec.rd:.3f} mm, D = {spec.model_depth:.4f} m,"
             f" {args.time:g} s, U over the last {args.window:g} s (and its asymptote)"]
    pairs = [tuple(float(x) for x in p.split(":")) for p in args.runs.split(",")]
    for pair in pairs:
        c0, gn = pair[:2]
        cfl = pair[2] if len(pair) > 2 else 1.0
        r = runs[pair] = run_one(spec, c0, gn, args.time, args.window, cfl)
        ref = runs[pairs[0]]
        g_n = 9.81 * np.cos(np.arctan(spec.slope)) * gn
        sink = ref["z"][-1] - r["z"][-1]
        lines.append(
            f"c_0 = {c0:4.1f} m/s (c_0 / u_max {c0 / r['u_max']:.1f}), g_n x {gn:4.2f}, C {cfl:g}:"
            f" U = {r['U']:.5f}"
            f" ({100 * (r['U'] / ref['U'] - 1):+.3f} %), asymptote {r['U_inf']:.5f}"
            f" ({100 * (r['U_inf'] / ref['U_inf'] - 1):+.3f} %),"
            f" tau {r['tau']:.1f} s; top row {1e3 * r['z'][-1]:.3f} mm (sunk {1e3 * sink:+.3f} mm"
            f" against c_0 = 16; compression g_n D / (2 c_0^2) x D ="
            f" {1e3 * g_n * spec.model_depth ** 2 / (2 * c0 ** 2):.3f} mm), mean row shift"
            f" {1e3 * np.mean(ref['z'] - r['z']):+.3f} mm, {r['steps']} steps")
        print(lines[-1], flush=True)
    out = os.path.join(HERE, "..", "results", args.out)
    with open(out, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
