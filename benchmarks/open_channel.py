"""Does the open (inflow/outflow) channel hold a uniform flow for 90 s? (issue 15)

    python benchmarks/open_channel.py --test S004H50 --periodic
    python benchmarks/open_channel.py --test S004H50 --start column --tag _cross
    python benchmarks/open_channel.py --test S004H50 --start rest --tag _cross
    python benchmarks/open_channel.py --test S002H60 --source inlet --outlet probe \
        --tag _inlet_probe
    python benchmarks/open_channel.py --test S004H50 --length 8 --time 20 --tag _cross_L8H_20s
    python benchmarks/open_channel.py --report

(The buffer options default to the consistent open channel's: the inflow read inside the
outlet, the outflow inside the inlet, row probes; `jaxsph.boundaries.open_channel`.)

The reference study's setting: S004H50 at d_p = 4 mm, fluid length L = 4 H, 90 s. Each run is
the consistent scheme (leapfrog, C = 1) at the test's column-calibrated R_d, from rest or from the
lattice column's steady profile (--start), with inflow/outflow ends, or (--periodic) the
periodic channel of the same length and start. Every --every seconds the script records the
space-averaged velocity U of all fluid, the depth-mean velocity of the fluid within L/16 of the
sections x = 0.25, 0.5, 0.75 L, eight bins of u and of the surface elevation along x, and the
volume counted through the inlet and the outlet; the series is rewritten after every sample, so
an interrupted run keeps what it had computed.

The study's three checks (of an open run of --time seconds, T):
- sections: the time means of the three sections' depth-mean velocity over t >= 35/90 T differ
  by at most 0.5 % of their mean;
- times: U averaged over one second around t = 35, 50 and 65 s (35/90, 50/90, 65/90 T) differs
  by at most 2 %;
- flux: the volume fluxes in and out over the run differ by less than 0.5 %.
Then U over t >= 35/90 T against the periodic run of the same scene (goal: within 5 %) and
against the columns at the same R_d (continuum, and the consistent scheme's own lattice column).
Rows go to results/open_channel.csv (a rerun replaces its row), series to
results/open_channel/<test>_<start|periodic><tag>.json; --report draws open_channel.png (U(t) of
every run, and the time-mean u(x) of the open runs) and prints the table of docs/results.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time

import numpy as np
from common import write_rows  # benchmarks/common.py

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results")
CSV = os.path.join(OUT, "open_channel.csv")
SERIES = os.path.join(OUT, "open_channel")
CHECK_TIMES = (35.0, 50.0, 65.0)  # s of the study's 90 s run
SECTIONS = (0.25, 0.5, 0.75)  # x / L


def sample(state, tags, length, bins, dp):
    """U, the depth-mean u at the sections, and per-bin u and surface elevation of one state
    (the bins as benchmarks/open_channel_budget.py samples them)."""
    from open_channel_budget import sample as sample_bins

    from jaxsph.state import FLUID

    _, surf, ub, big_u = sample_bins(state, tags, length, bins, dp)
    pos, vel = np.asarray(state.pos), np.asarray(state.vel)
    fluid = (np.asarray(tags.kind) == FLUID) & np.asarray(tags.active)
    x, u = pos[fluid, 0], vel[fluid, 0]
    sec = [float(np.mean(u[np.abs(x - f * length) < length / 16])) for f in SECTIONS]
    return big_u, sec, [float(v) for v in ub], [float(v) for v in surf]


def build(args):
    """The scene of one run and the columns' U at its R_d."""
    from jaxsph import columns
    from jaxsph.boundaries import open_channel
    from jaxsph.cases import calibrated_rd
    from jaxsph.runner import ChannelSpec, initial_velocity
    from jaxsph.scenes import channel
    from jaxsph.state import make_params

    rd = calibrated_rd(args.test)
    spec = ChannelSpec.from_case(args.test, rd=rd)
    vel = initial_velocity(spec, args.start, dp=args.dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    length = args.length * spec.depth
    kw = dict(depth=spec.depth, slope=spec.slope, rd=rd, dp=args.dp, length=length,
              sphere_diameter=0.024, velocity=vel, scheme="consistent",
              integrator="leapfrog", cfl=args.cfl)
    if args.periodic:
        scene = channel(**kw)
    else:
        scene = open_channel(**kw, source=args.source, interpolation=args.interpolation,
                             outlet=args.outlet)
    prm = make_params(rd=rd, slope=spec.slope, depth=spec.depth, length=length, mass=1.0,
                      sphere_diameter=0.024)
    u_col = {}
    for model, scheme in (("continuum", "k17"), ("lattice", "consistent")):
        prof = columns.steady_profile(prm, columns.ColumnConfig(
            model=model, dp=args.dp, turbulence="mixing-length", scheme=scheme))
        u_col[model] = float(columns.depth_mean_velocity(prof))
    return scene, spec, length, u_col


def checks(rec, duration):
    """The study's three checks and the late mean U of one run's series."""
    t, big_u = np.asarray(rec["t"]), np.asarray(rec["U"])
    late = t >= CHECK_TIMES[0] / 90.0 * duration
    out = {"U_late": float(np.mean(big_u[late])) if late.any() else float("nan")}
    sec = np.asarray(rec["sections"])[late]
    if sec.size:
        means = sec.mean(axis=0)
        out["sections"] = [float(v) for v in means]
        out["section_spread"] = float((means.max() - means.min()) / means.mean())
    at = []
    for tc in CHECK_TIMES:
        near = np.abs(t - tc / 90.0 * duration) <= 0.5 + 1e-9
        at.append(float(np.mean(big_u[near])) if near.any() else float("nan"))
    out["U_at_checks"] = at
    out["time_spread"] = float((np.nanmax(at) - np.nanmin(at)) / np.nanmean(at))
    return out


def run(args):
    from jaxsph.boundaries import FluxObserver, flux_balance
    from jaxsph.simulate import simulate

    scene, spec, length, u_col = build(args)
    name = f"{args.test}_{'periodic' if args.periodic else args.start}{args.tag}"
    os.makedirs(SERIES, exist_ok=True)
    path = os.path.join(SERIES, name + ".json")
    rec = {"test": args.test, "dp": args.dp, "length": length, "start": args.start,
           "periodic": args.periodic, "source": None if args.periodic else args.source,
           "interpolation": None if args.periodic else args.interpolation,
           "outlet": None if args.periodic else args.outlet,
           "duration": args.time, "columns_U": u_col, "x_bins": [],
           "t": [], "U": [], "sections": [], "u_bins": [], "surface": [],
           "vol_in": [], "vol_out": []}
    rec["x_bins"] = list(0.5 * (np.linspace(0, length, args.bins + 1)[1:]
                                + np.linspace(0, length, args.bins + 1)[:-1]))
    t0 = time.perf_counter()

    def on_chunk(info):
        c = info["carry"]
        big_u, sec, ub, surf = sample(c.state, c.tags, length, args.bins, args.dp)
        rec["t"].append(float(np.asarray(info["time"])))
        rec["U"].append(big_u)
        rec["sections"].append(sec)
        rec["u_bins"].append(ub)
        rec["surface"].append(surf)
        if c.accum is not None:
            rec["vol_in"].append(float(np.asarray(c.accum["vol_in"])))
            rec["vol_out"].append(float(np.asarray(c.accum["vol_out"])))
        rec["wall_s"] = time.perf_counter() - t0
        with open(path, "w") as f:
            json.dump(rec, f)
        print(f"t = {rec['t'][-1]:6.2f} s  U = {big_u:.4f}  sections "
              + " ".join(f"{v:.4f}" for v in sec), flush=True)

    dt_est = args.cfl * 1.2 * args.dp / 16.5
    blocks = max(1, int(round(args.every / dt_est / scene.cfg.shepard_every)))
    res = simulate(scene, duration=args.time, callback=on_chunk, blocks_per_chunk=blocks,
                   observer=None if args.periodic else FluxObserver())
    row = {"test": args.test, "dp": args.dp, "L_over_H": args.length,
           "run": "periodic" if args.periodic else "open", "start": args.start,
           "source": rec["source"] or "", "interpolation": rec["interpolation"] or "",
           "outlet": rec["outlet"] or "",
           "tag": args.tag, "time": args.time, "flags": int(res.flags),
           "wall_s": round(time.perf_counter() - t0, 1),
           "U_continuum": u_col["continuum"], "U_lattice_consistent": u_col["lattice"]}
    chk = checks(rec, args.time)
    row["U_late"] = chk["U_late"]
    if not args.periodic:
        fb = flux_balance(res)
        row.update(section_spread=chk.get("section_spread"), time_spread=chk["time_spread"],
                   flux_imbalance=float(fb["imbalance"]), q_in=float(fb["q_in"]),
                   q_out=float(fb["q_out"]))
        rec["flux_imbalance"] = row["flux_imbalance"]
    rec["checks"] = chk
    with open(path, "w") as f:
        json.dump(rec, f)
    rows = []
    if os.path.exists(CSV):
        with open(CSV) as f:
            rows = [r for r in csv.DictReader(f)
                    if not (r["test"] == row["test"] and r["run"] == row["run"]
                            and r["start"] == row["start"] and r["tag"] == row["tag"]
                            and float(r["dp"]) == row["dp"])]
    write_rows(CSV, rows + [row])
    print(json.dumps(row, indent=1))


def report():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(CSV) as f:
        rows = list(csv.DictReader(f))
    periodic = {(r["test"], r["dp"]): float(r["U_late"]) for r in rows if r["run"] == "periodic"}
    print("| test | run | start | inflow from / outlet / probe | U late [m/s] | / periodic |"
          " / lattice column | / continuum | sections | times | flux in-out |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        u = float(r["U_late"])
        per = periodic.get((r["test"], r["dp"]))
        cells = [r["test"], r["run"] + (f" ({r['tag']})" if r["tag"] else "")
                 + (f", L = {float(r['L_over_H']):g} H, {float(r['time']):g} s"
                    if float(r["L_over_H"]) != 4 or float(r["time"]) != 90 else ""), r["start"],
                 "/".join(r[k] for k in ("source", "outlet", "interpolation")) if r["source"]
                 else "-", f"{u:.4f}", f"{u / per:.3f}" if per else "-",
                 f"{u / float(r['U_lattice_consistent']):.3f}",
                 f"{u / float(r['U_continuum']):.3f}"]
        if int(r["flags"]):
            from jaxsph import status

            cells[4:] = [f"failed: {status.describe(int(r['flags']))}"] + ["-"] * 6
        elif r["run"] == "open":
            cells += [f"{100 * float(r[k]):{'+' if k == 'flux_imbalance' else ''}.2f} %"
                      if r.get(k) else "-"
                      for k in ("section_spread", "time_spread", "flux_imbalance")]
        else:
            cells += ["-", "-", "-"]
        print("| " + " | ".join(cells) + " |")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    colours = {"S004H50": "tab:blue", "S002H60": "tab:green", "S003H60": "tab:red"}
    failed = {f"{r['test']}_{'periodic' if r['run'] == 'periodic' else r['start']}{r['tag']}"
              for r in rows if int(r["flags"])}
    for fn in sorted(os.listdir(SERIES)):
        with open(os.path.join(SERIES, fn)) as f:
            rec = json.load(f)
        label = fn[:-5] + (" (failed)" if fn[:-5] in failed else "")
        style = {"lw": 2.5, "alpha": 0.4} if rec["periodic"] else {"lw": 1}
        if "probe" in fn:
            style["ls"] = "--" if "outlet_probe" in fn else ":"
        if "L8H" in fn or rec["start"] == "rest" and not rec["periodic"]:
            style["marker"], style["markevery"], style["ms"] = ".", 5, 4
        a1.plot(rec["t"], rec["U"], label=label, color=colours.get(rec["test"]), **style)
        if not rec["periodic"] and rec["t"] and fn[:-5] not in failed:
            t = np.asarray(rec["t"])
            late = t >= CHECK_TIMES[0] / 90.0 * rec["duration"]
            if late.any():
                ub = np.asarray(rec["u_bins"])[late].mean(axis=0)
                a2.plot(np.asarray(rec["x_bins"]) / rec["length"], ub, label=label,
                        color=colours.get(rec["test"]),
                        **{k: v for k, v in style.items() if k != "markevery"})
    a1.set_xlabel("t [s]")
    a1.set_ylabel("U, all fluid [m/s]")
    a1.set_title("U(t); thick pale: periodic, solid: cross, dashed/dotted: probed outlet",
                 fontsize=8)
    a1.legend(fontsize=6, ncol=2)
    a2.set_xlabel("x / L")
    a2.set_ylabel("time-mean u over t >= 35/90 T [m/s]")
    a2.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(os.path.join(OUT, "open_channel.png"), dpi=120)
    print("wrote", os.path.join(OUT, "open_channel.png"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--test", default="S004H50")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--length", type=float, default=4.0, help="fluid length L / H")
    ap.add_argument("--time", type=float, default=90.0)
    ap.add_argument("--start", default="column", choices=["rest", "column"])
    ap.add_argument("--periodic", action="store_true",
                    help="the periodic channel of the same length and start instead")
    ap.add_argument("--source", default="outlet", choices=["inlet", "outlet"],
                    help="where the inflow probes read the fluid (InflowOutflow.source)")
    ap.add_argument("--interpolation", default="row", choices=["shepard", "linear", "row"])
    ap.add_argument("--outlet", default="cross", choices=["frozen", "probe", "cross"],
                    help="what the outflow particles take (InflowOutflow.outlet)")
    ap.add_argument("--cfl", type=float, default=1.0)
    ap.add_argument("--every", type=float, default=1.0, help="seconds between samples")
    ap.add_argument("--bins", type=int, default=8)
    ap.add_argument("--tag", default="", help="suffix of the run's name")
    ap.add_argument("--report", action="store_true")
    args = ap.parse_args(argv)
    if args.report:
        report()
    else:
        run(args)


if __name__ == "__main__":
    main()
