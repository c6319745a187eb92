"""Simulated time to steady state of one flume test: from rest, from the log law, from a column.

    python benchmarks/spinup.py --test S004H40 --dp 0.004 --time 40 --out benchmarks/results

Runs the 2D periodic channel from each start, records the depth-mean velocity per chunk, and
reports when the spec's 2 % steady-state test (successive windows of --window seconds) first
passes, the final depth-mean velocity, the uniformity of the last window, and the wall time.
Writes a CSV of the time series and a PNG chart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np

from jaxsph import diagnostics
from jaxsph.runner import ChannelSpec, run_channels


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test", default="S004H40")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--rd", type=float, default=None)
    ap.add_argument("--time", type=float, default=40.0, help="simulated seconds per start")
    ap.add_argument("--window", type=float, default=1.0, help="steady-state window [s]")
    ap.add_argument("--inits", default="rest,column")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    spec = ChannelSpec.from_case(args.test, rd=args.rd)
    rows, series = [], {}
    for init in args.inits.split(","):
        t0 = time.perf_counter()
        res = run_channels([spec], dp=args.dp, duration=args.time,
                           average_from=args.time - 5 * args.window, init=init, quiet=True,
                           blocks_per_chunk=8)
        wall = time.perf_counter() - t0
        t, u = res["series"]["time"], res["series"]["depth_mean_u"]
        steady, t_steady, changes = diagnostics.steady_state(t, u, args.window)
        s = res["summaries"][0]
        rows.append({"init": init, "t_steady": t_steady, "steady_at_end": steady,
                     "U_end": float(u[-1]), "U_window": s["U_model"], "U_data": s["U_data"],
                     "uniformity": s["uniformity"], "steps": s["steps"], "wall_s": wall,
                     "status": s["status"]})
        series[init] = (t, u)
        print(json.dumps(rows[-1]))
    meta = {"test": args.test, "dp": args.dp, "rd": spec.rd, "machine": platform.machine(),
            "cpus": os.cpu_count(), "backend": jax.default_backend(), "jax": jax.__version__}
    with open(os.path.join(args.out, f"spinup_{args.test}.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for init, (t, u) in series.items():
        ax.plot(t, u, label=f"start: {init}")
    if spec.bulk_velocity:
        ax.axhline(spec.bulk_velocity, color="k", ls="--", lw=1, label="measured U")
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("depth-mean velocity [m/s]")
    ax.set_title(f"{args.test}, d_p = {args.dp * 1e3:g} mm, R_d = {spec.rd * 1e3:g} mm")
    ax.legend()
    fig.savefig(os.path.join(args.out, f"spinup_{args.test}.png"), dpi=120, bbox_inches="tight")
    np.savetxt(os.path.join(args.out, f"spinup_{args.test}.csv"),
               np.concatenate([np.stack([np.full_like(t, i), t, u], 1)
                               for i, (t, u) in enumerate(series.values())]),
               delimiter=",", header="start_index,time_s,depth_mean_u", comments="")


if __name__ == "__main__":
    main()
