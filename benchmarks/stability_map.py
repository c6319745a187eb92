"""Stability map of the explicit scheme over the Courant number C and the sound speed c_0.

    python benchmarks/stability_map.py --test S004H40 --dp 0.004 --time 0.5
    python benchmarks/stability_map.py --integrators predictor-corrector,leapfrog

For each integrator and (C, c_0) the channel runs from the log-law start. Each run is classed as
  stable        no flag, max |rho/rho0 - 1| <= 1 %,
  compressible  no blow-up, but the density deviation exceeded 1 % (weak compressibility broken),
  blow-up       the in-loop guard stopped it (non-finite values, particles leaving the domain, or
                |rho/rho0 - 1| beyond 50 %), with the step, time and cause it reported.
Writes stability_map.csv and stability_map.png under --out; with --add-to CSV..., the new rows
are added to those of earlier maps (rows without an integrator column are the predictor-corrector's;
each row keeps its own simulated time) and the chart shows them all.
"""

from __future__ import annotations

import argparse
import csv
import os
import time

import numpy as np
from common import write_rows  # benchmarks/common.py

from jaxsph import status
from jaxsph.runner import ChannelSpec, run_channels


def classify(summary, max_dev):
    if summary["flags"] & status.UNSTABLE:
        return "blow-up"
    return "compressible" if max_dev > 0.01 else "stable"


def earlier(paths, time_default):
    """Rows of earlier maps, typed like new ones (a missing integrator is the predictor-corrector,
    a missing time the 0.1 s of the first map)."""
    out = []
    for path in paths:
        with open(path) as f:
            for r in csv.DictReader(f):
                r.setdefault("integrator", "predictor-corrector")
                r["time"] = float(r.get("time") or 0.1)
                for k in ("c0", "cfl", "max_density_dev", "fail_time", "U_end", "wall_s"):
                    r[k] = float(r[k]) if r.get(k) not in (None, "") else float("nan")
                out.append(r)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test", default="S004H40")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--time", type=float, default=0.5)
    ap.add_argument("--cfl", default="0.1,0.25,0.4,0.6,0.8,1.0,1.5")
    ap.add_argument("--c0", default="4,8,16,32")
    ap.add_argument("--integrators", default="predictor-corrector")
    ap.add_argument("--add-to", nargs="*", default=[],
                    help="earlier stability_map CSVs whose rows are kept beside the new ones")
    ap.add_argument("--no-run", action="store_true", help="only merge and chart --add-to")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    spec = ChannelSpec.from_case(args.test)
    rows = []
    grid = [(integ, float(c0), float(cfl)) for integ in args.integrators.split(",")
            for c0 in args.c0.split(",") for cfl in args.cfl.split(",")]
    if args.no_run:
        grid = []
    for integ, c0, cfl in grid:
        t0 = time.perf_counter()
        try:
            res = run_channels([spec], dp=args.dp, duration=args.time, init="log-law",
                               quiet=True, blocks_per_chunk=2,
                               cfg_kw={"cfl": cfl, "sound_speed": c0, "density_bound": 0.5,
                                       "integrator": integ})
        except RuntimeError as err:  # capacity regrowth ran away: particles clumping
            row = {"integrator": integ, "time": args.time, "c0": c0, "cfl": cfl,
                   "class": "blow-up",
                   "max_density_dev": float("nan"),
                   "steps": -1, "fail_step": -1, "fail_time": float("nan"),
                   "cause": f"capacity runaway: {str(err)[:80]}", "U_end": float("nan"),
                   "wall_s": time.perf_counter() - t0}
            rows.append(row)
            print(row, flush=True)
            continue
        s = res["summaries"][0]
        dev = float(np.max(res["series"]["max_density_dev"]))
        row = {"integrator": integ, "time": args.time, "c0": c0, "cfl": cfl,
               "class": classify(s, dev),
               "max_density_dev": dev,
               "steps": s["steps"], "fail_step": s["fail_step"], "fail_time": s["fail_time"],
               "cause": s["status"], "U_end": float(res["series"]["depth_mean_u"][-1]),
               "wall_s": time.perf_counter() - t0}
        rows.append(row)
        print(row, flush=True)
    rows = earlier(args.add_to, args.time) + rows
    longest = {}  # one row per (integrator, c0, C): the longest run
    for r in rows:
        key = (r["integrator"], float(r["c0"]), float(r["cfl"]))
        if key not in longest or float(r["time"]) >= float(longest[key]["time"]):
            longest[key] = r
    rows = list(longest.values())
    path = write_rows(os.path.join(args.out, "stability_map.csv"), rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"stable": "tab:green", "compressible": "tab:orange", "blow-up": "tab:red"}
    integs = list(dict.fromkeys(r["integrator"] for r in rows))
    fig, axes = plt.subplots(1, len(integs), figsize=(6 * len(integs), 4), squeeze=False)
    for ax, integ in zip(axes[0], integs, strict=True):
        for cls, col in colours.items():
            sel = [r for r in rows if r["class"] == cls and r["integrator"] == integ]
            ax.scatter([r["cfl"] for r in sel], [r["c0"] for r in sel], c=col, s=80, label=cls)
            for r in sel:
                if np.isfinite(r["max_density_dev"]):
                    ax.annotate(f"{100 * r['max_density_dev']:.2g}%", (r["cfl"], r["c0"]),
                                fontsize=7, xytext=(6, -3), textcoords="offset points")
        ax.set_xlabel("Courant number C")
        ax.set_ylabel("sound speed c_0 [m/s]")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log", base=2)
        times = sorted({float(r["time"]) for r in rows if r["integrator"] == integ})
        ax.set_title(f"{integ}: {args.test}, d_p = {args.dp * 1e3:g} mm,"
                     f" {', '.join(f'{t:g}' for t in times)} s from the log law", fontsize=9)
        ax.legend(fontsize=8)
    fig.savefig(os.path.join(args.out, "stability_map.png"), dpi=120, bbox_inches="tight")
    print("wrote", path)


if __name__ == "__main__":
    main()
