"""Does the forward-mode derivative dU/dR_d of a 2D run converge, and to the finite difference?

For each test and start, one run carries its tangent (`run_ensemble(..., tangent=True)`,
`jaxsph.tangents`) and two plain runs at R_d (1 +- step) from the same start (the same member
seed, each with its own column start and, in the crest datum, its own depth) give the central
difference. Both are recorded in time (the tangent's d<u>/dR_d and the difference of the two
runs' <u>(t)) and over the averaging window (dU/dR_d of the bulk velocity above the datum).

    python benchmarks/tangent_convergence.py                       # 3 tests, 2 starts, 30 s
    python benchmarks/tangent_convergence.py --cost                # tangent run vs plain run
    python benchmarks/tangent_convergence.py --report              # -> txt and png

Settings are the calibration's (`EnsembleSettings()`: 4 mm, leapfrog C = 1, c_0 rule and the
scaled bed-normal gravity, 10 columns), float32; "column" is the calibration's start (0.01 d_p
member noise), "disordered" a 0.3 d_p displacement of every fluid particle. The window is the
last 5 s; `--no-asymptote` by default, so that both sides are plain window means.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results", "tangent_convergence")
TESTS = ("S002H60", "S004H40", "S003H80")
STARTS = {"column": 0.01, "disordered": 0.3}


def shipped_rd():
    """The shipped 2D calibration's R_d at 4 mm (crest datum) of every test."""
    from jaxsph.cases import calibrated_rd, case_ids

    return {t: calibrated_rd(t, dp=0.004, scheme="consistent") for t in case_ids()}


def run(tests, start, duration, window, step, tag, options, members=1, chunk=0.5):
    from calibration.ensemble import EnsembleSettings, run_ensemble
    from jaxsph.runner import ChannelSpec

    rd = shipped_rd()
    s = EnsembleSettings(duration=duration, window=window, members=members, noise=STARTS[start],
                         asymptote=False, buckets=1, chunk=chunk)
    specs = [ChannelSpec.from_case(t, rd=rd[t]) for t in tests]
    c0 = time.process_time()
    tan = run_ensemble(specs, s, tangent=True, label=f"tangent {start}", tangent_options=options)
    c1 = time.process_time()
    pm = [dataclasses.replace(sp, rd=sp.rd * (1 + sg * step)) for sp in specs for sg in (1, -1)]
    plain = run_ensemble(pm, s, label=f"plain {start}", log=None)
    c2 = time.process_time()
    out = {"start": start, "noise": STARTS[start], "duration": duration, "window": window,
           "step": step, "settings": dataclasses.asdict(s), "cpu_tangent": c1 - c0,
           "cpu_plain": c2 - c1, "options": options, "tests": {}}
    for i, sp in enumerate(specs):
        up, dn = 2 * i, 2 * i + 1
        # each member's own difference (the same member seed on both sides): their spread is
        # the differences' noise from the particle arrangement
        fd_m = (plain.bulk[up] - plain.bulk[dn]) / (2 * step * sp.rd)
        t = np.asarray(tan.series[i]["t"])
        fd_series = (np.asarray(plain.series[up]["u"])[:, 0] - np.asarray(plain.series[dn]["u"])
                     [:, 0]) / (2 * step * sp.rd)
        out["tests"][sp.test_id] = {
            "rd": sp.rd, "U": float(tan.bulk[i, 0]), "dU_tangent": float(np.mean(tan.dbulk[i])),
            "dU_fd": float(np.mean(fd_m)), "dU_fd_members": fd_m.tolist(),
            "dU_tangent_members": tan.dbulk[i].tolist(),
            "U_up": float(plain.bulk[up, 0]), "U_dn": float(plain.bulk[dn, 0]),
            "t": t.tolist(), "du_tangent": np.asarray(tan.dseries[i])[:, 0].tolist(),
            "t_fd": np.asarray(plain.series[up]["t"]).tolist(), "du_fd": fd_series.tolist(),
            "u": np.asarray(tan.series[i]["u"])[:, 0].tolist(),
            "steps": int(tan.steps[i, 0]), "flags": int(tan.flags[i, 0]),
            "flags_fd": [int(plain.flags[up, 0]), int(plain.flags[dn, 0])],
        }
        r = out["tests"][sp.test_id]
        print(f"{start:10s} {sp.test_id}: dU/dR_d tangent {r['dU_tangent']:.4f}, central"
              f" difference {r['dU_fd']:.4f} 1/s ({100 * (r['dU_tangent'] / r['dU_fd'] - 1):+.2f}"
              " %)", flush=True)
    os.makedirs(OUT, exist_ok=True)
    path = os.path.join(OUT, f"{tag}_{start}.json")
    with open(path, "w") as f:
        json.dump(out, f)
    print("wrote", path)


def cost_child(kind, duration):
    """One run in this process (for --cost): prints CPU-s of a warm run and the peak RSS."""
    from calibration.ensemble import EnsembleSettings, run_ensemble
    from calibration.newton import GRADIENT_TANGENT
    from jaxsph.runner import ChannelSpec

    rd = shipped_rd()["S002H60"]
    spec = [ChannelSpec.from_case("S002H60", rd=rd)]
    tangent = kind == "tangent"
    warm = EnsembleSettings(duration=3.0, window=2.5, members=1, asymptote=False)
    opts = GRADIENT_TANGENT if tangent else None
    run_ensemble(spec, warm, tangent=tangent, tangent_options=opts, log=None)  # compiles
    s = EnsembleSettings(duration=duration, window=2.5, members=1, asymptote=False)
    c0, w0 = time.process_time(), time.perf_counter()
    r = run_ensemble(spec, s, tangent=tangent, tangent_options=opts, log=None)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    print(json.dumps({"kind": kind, "duration": duration, "cpu": cpu, "wall": wall,
                      "steps": int(r.steps[0, 0]),
                      "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def cost():
    rows = []
    for kind, duration in (("plain", 4.0), ("tangent", 4.0), ("tangent", 12.0)):
        p = subprocess.run([sys.executable, __file__, "--cost-child", kind, str(duration)],
                           capture_output=True, text=True, check=True)
        rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "cost.json"), "w") as f:
        json.dump(rows, f)


def report():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = sorted(f for f in os.listdir(OUT) if f.endswith(".json") and f != "cost.json")
    lines = ["dU/dR_d of the bulk velocity over the last window: forward-mode tangent against"
             " the central difference of two runs at R_d (1 +- step), same start",
             f"{'run':28s} {'test':9s} {'R_d mm':>7s} {'tangent':>9s} {'central':>9s}"
             f" {'diff %':>7s}"]
    cols = min(3, max(1, len(files)))
    rows = -(-max(1, len(files)) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 4 * rows), squeeze=False)
    for ax in axes.flat[len(files):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, files):  # noqa: B905 (more axes than files)
        with open(os.path.join(OUT, name)) as f:
            d = json.load(f)
        for k, (tid, r) in enumerate(d["tests"].items()):
            spread = ""
            if len(r.get("dU_fd_members", [])) > 1:
                fm = np.asarray(r["dU_fd_members"])
                spread = (f"   members' differences {fm.min():.4f} .. {fm.max():.4f} (std"
                          f" {100 * fm.std(ddof=1) / abs(fm.mean()):.2f} %, of their mean"
                          f" {100 * fm.std(ddof=1) / np.sqrt(fm.size) / abs(fm.mean()):.2f} %)")
            lines.append(f"{name[:-5]:28s} {tid:9s} {1e3 * r['rd']:7.3f} {r['dU_tangent']:9.4g}"
                         f" {r['dU_fd']:9.4f} {100 * (r['dU_tangent'] / r['dU_fd'] - 1):+7.2f}"
                         + spread)
            c = f"C{k}"
            grows = np.nanmax(np.abs(np.asarray(r["du_tangent"], float))) > 100
            # the paths held: each test's curves over the mean of its central difference over
            # the run's last window, so that a per-cent departure shows
            t_fd, du_fd = np.asarray(r["t_fd"]), np.asarray(r["du_fd"])
            ref = 1.0 if grows else abs(float(np.mean(du_fd[t_fd > t_fd[-1] - d["window"]])))
            ax.plot(r["t"], np.asarray(r["du_tangent"], float) / ref, color=c,
                    label=f"{tid} tangent")
            ax.plot(t_fd, du_fd / ref, color=c, ls=":", label=f"{tid} central difference")
        if max(abs(np.nan_to_num(np.asarray(r["du_tangent"], float))).max()
               for r in d["tests"].values()) > 100:  # the paths followed: it grows
            ax.set_yscale("symlog", linthresh=10)
        opts = d.get("options") or {}
        n_members = len(next(iter(d["tests"].values())).get("dU_fd_members", [0]))
        ax.set_title(f"{name[:-5]}: {d['start']} start ({d['noise']:g} d_p), {d['duration']:g} s;"
                     f" paths {opts.get('positions', 'followed')}"
                     + (f" (tau {opts.get('relax_time', 0.25):g} s)"
                        if opts.get("positions") == "relaxed" else "")
                     + (", tangent from 0" if opts.get("start") == "geometry" else "")
                     + (", dt traced" if opts.get("time_step") == "traced" else "")
                     + (f", {n_members} members" if n_members > 1 else ""), fontsize=8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("d<u>/dR_d [1/s]" if ax.get_yscale() == "symlog" else
                      "d<u>/dR_d / |central difference, last window|")
        ax.legend(fontsize=7)
        lines.append(f"   CPU-s: tangent runs {d['cpu_tangent']:.0f}, plain runs (2 per test)"
                     f" {d['cpu_plain']:.0f}")
    cpath = os.path.join(OUT, "cost.json")
    if os.path.exists(cpath):
        with open(cpath) as f:
            rows = json.load(f)
        lines.append("cost (S002H60, one member, warm, CPU-s per simulated second; peak RSS):")
        for r in rows:
            lines.append(f"   {r['kind']:8s} {r['duration']:5.1f} s: {r['cpu'] / r['duration']:.2f}"
                         f" CPU-s/s, {r['steps']} steps, {r['max_rss_mb']:.0f} MB")
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "results", "tangent_convergence.png"), dpi=120)
    text = "\n".join(lines)
    with open(os.path.join(HERE, "results", "tangent_convergence.txt"), "w") as f:
        f.write(text + "\n")
    print(text)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tests", nargs="+", default=list(TESTS))
    ap.add_argument("--starts", nargs="+", default=list(STARTS), choices=list(STARTS))
    ap.add_argument("--time", type=float, default=30.0)
    ap.add_argument("--window", type=float, default=5.0)
    ap.add_argument("--step", type=float, default=0.01, help="relative R_d step of the differences")
    ap.add_argument("--tag", default="run")
    ap.add_argument("--members", type=int, default=1)
    ap.add_argument("--cost", action="store_true")
    ap.add_argument("--cost-child", nargs=2)
    ap.add_argument("--report", action="store_true")
    from jaxsph.tangents import POSITIONS, TIME_STEPS

    ap.add_argument("--positions", default="frozen", choices=list(POSITIONS))
    ap.add_argument("--time-step", default="frozen", choices=list(TIME_STEPS))
    ap.add_argument("--relax-time", type=float, default=None,
                    help="--positions relaxed: its time scale [s] (default tangents.RELAX_TIME)")
    ap.add_argument("--chunk", type=float, default=0.5,
                    help="simulated seconds between host checks, of both sides")
    ap.add_argument("--start-tangent", default="scene", choices=["scene", "geometry"],
                    help="geometry: the velocities' tangent starts at zero")
    a = ap.parse_args()
    if a.cost_child:
        return cost_child(a.cost_child[0], float(a.cost_child[1]))
    if a.cost:
        return cost()
    if a.report:
        return report()
    for st in a.starts:
        run(a.tests, st, a.time, a.window, a.step, a.tag,
            {"positions": a.positions, "time_step": a.time_step, "start": a.start_tangent,
             **({"relax_time": a.relax_time} if a.relax_time else {})},
            a.members, a.chunk)


if __name__ == "__main__":
    main()
