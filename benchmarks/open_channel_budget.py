"""Why does the open (inflow/outflow) channel accelerate? A first diagnostic (issue 15).

    python benchmarks/open_channel_budget.py --test S004H50 --dp 0.004 --time 6

Hypothesis (from the module docstring of `boundaries/inflow_outflow.py`): nothing holds the
free-surface level at the outlet, so the surface draws down towards it; a surface falling faster
than the bed drives the flow harder than the uniform flow's slope S0, and the channel becomes a
gradually varied, accelerating flow. If so, the water surface's slope along the channel exceeds
S0 from the first seconds, and U grows with it. The script runs the open channel of the reference
study's scheme (k17, predictor-corrector at C = 0.25; the only scheme open ends have) from the
lattice column's profile at the column-calibrated R_d and, every --every seconds, records in
--bins bins along x: the free-surface elevation (the mean height of each bin's highest fluid
particles, one per column), the fluid's mean u, and the depth-mean velocity U of all fluid; at
the end the volume fluxes in and out. Prints the surface slope from a straight-line fit
(positive: falling towards the outlet) against S0, and writes
open_channel_budget_<test>_L<L/H>H.json under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from jaxsph.boundaries import FluxObserver, flux_balance, open_channel
from jaxsph.cases import calibrated_rd
from jaxsph.runner import ChannelSpec, initial_velocity
from jaxsph.simulate import simulate
from jaxsph.state import FLUID


def sample(state, tags, length, bins, dp):
    """(bin centres, surface elevation per bin, mean u per bin, U of all fluid) of one state."""
    pos, vel = np.asarray(state.pos), np.asarray(state.vel)
    fluid = (np.asarray(tags.kind) == FLUID) & np.asarray(tags.active)
    x, z, u = pos[fluid, 0], pos[fluid, 1], vel[fluid, 0]
    edges = np.linspace(0.0, length, bins + 1)
    surf, ub = np.full(bins, np.nan), np.full(bins, np.nan)
    for b in range(bins):
        sel = (x >= edges[b]) & (x < edges[b + 1])
        if not sel.any():
            continue
        per_col = max(1, int(round((edges[b + 1] - edges[b]) / dp)))
        surf[b] = float(np.mean(np.sort(z[sel])[-per_col:]))  # the top particle of each column
        ub[b] = float(np.mean(u[sel]))
    return 0.5 * (edges[1:] + edges[:-1]), surf, ub, float(np.mean(u))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--test", default="S004H50")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--length", type=float, default=4.0, help="fluid length L / H")
    ap.add_argument("--time", type=float, default=6.0)
    ap.add_argument("--every", type=float, default=0.25, help="seconds between samples")
    ap.add_argument("--bins", type=int, default=8)
    ap.add_argument("--scheme", default="k17", choices=["k17", "consistent"])
    ap.add_argument("--integrator", default="predictor-corrector",
                    choices=["predictor-corrector", "leapfrog"])
    ap.add_argument("--cfl", type=float, default=None,
                    help="Courant number (default 0.25, 1.0 for the leapfrog)")
    ap.add_argument("--interpolation", default="shepard", choices=["shepard", "linear", "row"],
                    help="the inflow probe's kernel average (InflowOutflow.interpolation)")
    ap.add_argument("--outlet", default="frozen", choices=["frozen", "probe"])
    ap.add_argument("--source", default="inlet", choices=["inlet", "outlet"],
                    help="where the inflow probe reads the fluid (InflowOutflow.source)")
    ap.add_argument("--tag", default="", help="suffix of the output file name")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)

    spec = ChannelSpec.from_case(args.test, rd=calibrated_rd(args.test))
    vel = initial_velocity(spec, "column", dp=args.dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    length = args.length * spec.depth
    cfl = args.cfl or (1.0 if args.integrator == "leapfrog" else 0.25)
    sc = open_channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=args.dp,
                      length=length, sphere_diameter=0.024, velocity=vel, cfl=cfl,
                      scheme=args.scheme, integrator=args.integrator,
                      interpolation=args.interpolation, outlet=args.outlet,
                      source=args.source)
    rec = {"t": [], "U": [], "surface": [], "u_bins": [], "surface_slope": []}
    xc = None

    def on_chunk(info):
        nonlocal xc
        xc, s, ub, U = sample(info["carry"].state, info["carry"].tags, length, args.bins, args.dp)
        rec["t"].append(float(np.asarray(info["time"])))
        rec["U"].append(U)
        rec["surface"].append(s.tolist())
        rec["u_bins"].append(ub.tolist())
        slope = float(-np.polyfit(xc, s, 1)[0])  # (positive: falling towards the outlet)
        rec["surface_slope"].append(slope)
        print(f"t = {rec['t'][-1]:6.2f} s  U = {U:.4f}  surface slope {slope:+.5f}"
              f" (S0 {spec.slope})  inlet/outlet surface {1e3 * s[0]:.2f} / {1e3 * s[-1]:.2f} mm",
              flush=True)

    t0 = time.perf_counter()
    dt_est = cfl * 1.2 * args.dp / 16.5
    blocks = max(1, int(round(args.every / dt_est / sc.cfg.shepard_every)))
    res = simulate(sc, duration=args.time, observer=FluxObserver(), callback=on_chunk,
                   blocks_per_chunk=blocks)
    fb = flux_balance(res)
    t, slopes = np.asarray(rec["t"]), np.asarray(rec["surface_slope"])
    out = {"test": args.test, "dp": args.dp, "length": length, "S0": spec.slope,
           "wall_s": time.perf_counter() - t0, "x": xc.tolist(), **rec,
           "q_in": float(fb["q_in"]), "q_out": float(fb["q_out"]),
           "flux_imbalance": float(fb["imbalance"])}
    os.makedirs(args.out, exist_ok=True)
    name = f"open_channel_budget_{args.test}_L{args.length:g}H{args.tag}.json"
    path = os.path.join(args.out, name)
    with open(path, "w") as f:
        json.dump(out, f)
    late = t > t[-1] / 2
    print(f"U {rec['U'][0]:.4f} -> {rec['U'][-1]:.4f} m/s; mean surface slope over the second"
          f" half {np.mean(slopes[late]):+.5f} against S0 {spec.slope}; volume"
          f" flux in/out {fb['q_in']:.5f} / {fb['q_out']:.5f} m^2/s"
          f" ({100 * fb['imbalance']:+.2f} %); wrote {path}")


if __name__ == "__main__":
    main()
