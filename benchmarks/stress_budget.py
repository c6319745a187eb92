"""Where the momentum goes in the 2D channel: the shear stress budget across horizontal planes.

    python benchmarks/stress_budget.py --test S002H60 --dps 0.005,0.004 --time 40 --window 5

A steady uniform flow carries, across every plane z0, the weight of the water above it along the
slope. In the 2D particle solver that stress is carried by four things: the SPS stress, the
laminar viscosity, the pressure forces between particles (all three as pair forces across the
plane: `physics.rates.plane_shear_stress`) and advection, the resolved Reynolds stress -<u'w'>
(`diagnostics.ProfileObserver`). The lattice column has only the first two. This script runs the
2D periodic channel from the lattice column's steady profile (leapfrog, C = 1, L = 2H, as the
speed-accuracy study) and averages each term over the last --window seconds (the pair terms
from one snapshot per chunk), and over the first chunk for comparison. Writes
stress_budget_<test>.csv under --out (one row per d_p, time window and plane) and prints the
shares of the weight above at mid-depth.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np
from common import write_rows  # benchmarks/common.py

from jaxsph import diagnostics, neighbors
from jaxsph.cases import calibrated_rd
from jaxsph.physics.rates import plane_shear_stress
from jaxsph.runner import ChannelSpec, initial_velocity
from jaxsph.scenes import channel
from jaxsph.simulate import simulate

TERMS = ("pressure", "sps", "laminar")


def run_one(spec, dp, args):
    h = spec.depth
    vel = initial_velocity(spec, "column", dp=dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    scene = channel(depth=h, slope=spec.slope, rd=spec.rd, dp=dp, length=args.length * h,
                    velocity=vel, cfl=args.cfl, integrator=args.integrator,
                    scheme="k17")  # its pair-crossing budget is that of the k17 pair forces
    planes = h * np.linspace(0.1, 0.9, 17)
    n_bins = int(round(1.05 * h / dp))
    obs = diagnostics.ProfileObserver(n_bins=n_bins, window=args.window)
    budget = jax.jit(plane_shear_stress, static_argnums=4)
    sums = {"first": [], "last": []}

    def snapshot(s, t, cfg):
        nbrs = neighbors.build(s.pos, t.active, scene.params.length, cfg)
        return {k: np.asarray(v) for k, v in budget(s, t, nbrs, scene.params, cfg,
                                                     planes).items()}

    sums["first"].append(snapshot(scene.state, scene.tags, scene.cfg))  # the lattice start

    def on_chunk(info):
        if float(info["time"]) > args.time - args.window:
            sums["last"].append(snapshot(info["carry"].state, info["carry"].tags, info["cfg"]))

    t0 = time.perf_counter()
    res = simulate(scene, duration=args.time, observer=obs, callback=on_chunk,
                   blocks_per_chunk=8)
    wall = time.perf_counter() - t0
    prof = diagnostics.profiles(res.accum, scene.params, obs)
    ok = np.isfinite(prof["reynolds_xz"])
    rey = np.interp(planes, prof["z"][ok], prof["reynolds_xz"][ok])
    sps_particles = np.interp(planes, prof["z"][ok], prof["tau_xz"][ok])
    rows = []
    for when, snaps in sums.items():  # "first": the lattice start, one snapshot
        mean = {k: np.mean([s[k] for s in snaps], 0) for k in (*TERMS, "weight_above")}
        for i, z0 in enumerate(planes):
            r = {"test_id": spec.test_id, "dp": dp, "window": when, "snapshots": len(snaps),
                 "z_over_h": z0 / h, **{k: float(mean[k][i]) for k in TERMS},
                 "reynolds": float(rey[i]) if when == "last" else 0.0,
                 "sps_particle_mean": float(sps_particles[i]) if when == "last" else float("nan"),
                 "weight_above": float(mean["weight_above"][i]), "wall_s": wall,
                 "status": str(res.flags)}
            r["sum"] = r["pressure"] + r["sps"] + r["laminar"] + r["reynolds"]
            rows.append(r)
        mid = [r for r in rows[-len(planes):] if 0.2 < r["z_over_h"] < 0.8]
        shares = {k: np.mean([r[k] / r["weight_above"] for r in mid])
                  for k in (*TERMS, "reynolds", "sum")}
        print(f"{spec.test_id} d_p = {1e3 * dp:g} mm, {when} window ({len(snaps)} snapshots):"
              " mid-depth shares of the weight above: "
              + ", ".join(f"{k} {v:.2f}" for k, v in shares.items()), flush=True)
    return rows


def read_rows(path):
    """The rows of an earlier run's CSV (numbers as floats), or [] if there is none."""
    import csv

    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [{k: v if k in ("test_id", "window", "status") else float(v)
                 for k, v in r.items()} for r in csv.DictReader(f)]


def figure(rows, path):
    """Each term's share of the weight above against z/H, one panel per d_p (last window), the
    lattice start's sum dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dps = sorted({r["dp"] for r in rows}, reverse=True)
    fig, axes = plt.subplots(1, len(dps), figsize=(5 * len(dps), 4.2), squeeze=False)
    for ax, dp in zip(axes[0], dps, strict=True):
        for when, style in (("first", ":"), ("last", "-")):
            rs = [r for r in rows if r["dp"] == dp and r["window"] == when]
            z = np.array([r["z_over_h"] for r in rs])
            w = np.array([r["weight_above"] for r in rs])
            keys = ("sum",) if when == "first" else ("pressure", "sps", "laminar", "reynolds",
                                                     "sum")
            for k in keys:
                ax.plot(np.array([r[k] for r in rs]) / w, z, style, lw=2 if k == "sum" else 1,
                        label=f"{k} ({'lattice start' if when == 'first' else 'last window'})")
        ax.axvline(1.0, color="k", lw=0.8)
        ax.set_title(f"{rows[0]['test_id']}, d_p = {1e3 * dp:g} mm: shear stress / weight above",
                     fontsize=9)
        ax.set_xlabel("share of g_x x (water above the plane)")
        ax.set_ylabel("z / H")
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=120, bbox_inches="tight")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--test", default="S002H60")
    ap.add_argument("--dps", default="0.005,0.004")
    ap.add_argument("--time", type=float, default=40.0)
    ap.add_argument("--window", type=float, default=5.0)
    ap.add_argument("--length", type=float, default=2.0, help="L / H")
    ap.add_argument("--integrator", default="leapfrog")
    ap.add_argument("--cfl", type=float, default=1.0)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--figure-only", action="store_true",
                    help="redraw the figure from the CSV written before")
    args = ap.parse_args(argv)
    if args.figure_only:
        path = os.path.join(args.out, f"stress_budget_{args.test}.csv")
        figure(read_rows(path), os.path.splitext(path)[0] + ".png")
        return
    spec = ChannelSpec.from_case(args.test, rd=calibrated_rd(args.test))
    dps = [float(v) for v in args.dps.split(",")]
    rows = read_rows(os.path.join(args.out, f"stress_budget_{args.test}.csv"))
    rows = [r for r in rows if r["dp"] not in dps]  # a rerun of a d_p replaces its rows
    for dp in dps:
        rows += run_one(spec, dp, args)
        path = write_rows(os.path.join(args.out, f"stress_budget_{args.test}.csv"), rows)
    png = os.path.splitext(path)[0] + ".png"
    figure(rows, png)
    print(f"wrote {path} and {png}")


if __name__ == "__main__":
    main()
