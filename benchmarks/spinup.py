"""Simulated time to steady state of one flume test: from rest, from the log law, from a column.

    python benchmarks/spinup.py --test S004H40 --dp 0.004 --time 40 --out benchmarks/results

Runs the 2D periodic channel from each start (all starts as one vmapped batch), records the
depth-mean velocity per chunk, and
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

from jaxsph import diagnostics, status
from jaxsph.batch import stack
from jaxsph.diagnostics import ProfileObserver
from jaxsph.runner import ChannelSpec, build_scenes
from jaxsph.simulate import simulate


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
    inits = args.inits.split(",")
    # all starts advance together as one vmapped batch: one compilation, shared per-step overhead
    scenes = [build_scenes([spec], dp=args.dp, sphere_diameter=0.024, init=init,
                           turbulence="mixing-length", cfg_kw={}, dtype=None)[0]
              for init in inits]
    batch = stack(scenes)
    obs = ProfileObserver(n_bins=int(1.05 * spec.depth / args.dp), window=5 * args.window)
    log = {"t": [], "u": []}

    last = [time.perf_counter()]
    partial = os.path.join(args.out, f"spinup_{args.test}_partial.csv")

    def on_chunk(info):
        log["t"].append(info["time"].copy())
        log["u"].append(np.asarray(diagnostics.depth_mean_velocity(info["carry"].state,
                                                                   info["carry"].tags)))
        if time.perf_counter() - last[0] > 60:  # keep what has been computed if interrupted
            np.savetxt(partial, np.concatenate([np.asarray(log["t"]), np.asarray(log["u"])], 1),
                       delimiter=",", header=",".join([f"t_{i}" for i in inits]
                                                      + [f"u_{i}" for i in inits]), comments="")
            last[0] = time.perf_counter()

    t0 = time.perf_counter()
    res = simulate(batch, duration=args.time, observer=obs, callback=on_chunk,
                   blocks_per_chunk=8)
    wall = time.perf_counter() - t0
    prof = diagnostics.profiles(res.accum, batch.params, obs)
    t_all, u_all = np.asarray(log["t"]), np.asarray(log["u"])
    rows, series = [], {}
    for i, init in enumerate(inits):
        t, u = t_all[:, i], u_all[:, i]
        steady, t_steady, changes = diagnostics.steady_state(t, u, args.window)
        count = prof["count"][i]
        rows.append({"init": init, "t_steady": t_steady, "steady_at_end": steady,
                     "U_end": float(u[-1]),
                     "U_last_window": float(np.nansum(prof["u"][i] * count) / np.sum(count)),
                     "U_data": spec.bulk_velocity,
                     "uniformity": diagnostics.uniformity(prof["station_u"][i]),
                     "steps": int(res.steps[i]), "wall_s_batch": wall,
                     "status": status.describe(int(res.flags[i]))})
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
