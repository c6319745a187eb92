"""What each cost lever of the 2D calibration does to its answer (issue 27).

    python benchmarks/calibration_cost.py --name c8 --sound-speed 8            # all twelve
    python benchmarks/calibration_cost.py --name c8h --sound-speed 8 --cfl 0.5 --tests S004H100
    python benchmarks/calibration_cost.py --report                             # the table

One run is one 2D stage of `jaxsph calibrate --model sph --dp 0.004` (crest datum, bulk loss):
every test's ensemble at the R_d its recorded calibration ran at (`R_d_run` of
results/calibration_2d_4mm_crest/calibration.csv, the issue-26 code at c_0 = 16 m/s, 30 s), with
the settings changed as asked (unchanged: the record's c_0 = 16 m/s, 30 s, window 5 s, no
asymptote, full bed-normal gravity; `--sound-speed 0` is the rule of
`EnsembleSettings(sound_speed=None)`, `--compression 16` scales the bed-normal gravity to keep the
compression of c_0 = 16 m/s). The search's
answer is R_d_run moved by the corrected column's slope, so a change dU of the stage's bulk
velocity moves the calibrated R_d by
dR = dU / (dU_column / dR_d) (the lattice column's slope at R_d_run, from two column
evaluations at R_d_run (1 +- 1 %)); that is what is reported, beside U, the CPU time and the
members' U(t) series (kept so that run-length estimators can be tried on them afterwards).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
RECORD = os.path.join(HERE, "results", "calibration_2d_4mm_crest", "calibration.csv")
OUT = os.path.join(HERE, "results", "calibration_cost")


def record():
    with open(RECORD) as f:
        return {r["test_id"]: r for r in csv.DictReader(f)}


def column_slopes(profiles, settings, rd):
    """dU/dR_d of the lattice column (the search's cheap model) at rd, per profile."""
    import jax.numpy as jnp  # noqa: F401

    from calibration import corrected, losses
    from calibration.models import make_targets

    column = corrected.low_fidelity(settings, profiles)
    out = []
    for p, r in zip(profiles, rd, strict=True):
        t = make_targets([p], repeats=2)
        ev = column.evaluate(np.array([0.99 * r, 1.01 * r]), t, losses.loss_weights("bulk"))
        u = np.asarray(ev.metrics["U_model"], float)
        out.append(float((u[1] - u[0]) / (0.02 * r)))
    return out


def run(args):
    import jax

    jax.config.update("jax_enable_x64", True)
    from calibration import calibrate2d, data
    from calibration.ensemble import EnsembleSettings, run_ensemble

    rec = record()
    tests = args.tests or list(rec)
    profiles = data.reconstructions(tests)
    rd = [float(rec[t]["R_d_run"]) for t in tests]
    over = {k: v for k, v in (("cfl", args.cfl), ("duration", args.duration),
                              ("window", args.window), ("members", args.members))
            if v is not None}
    # the record's settings unless changed; --sound-speed 0: the rule (EnsembleSettings None)
    over["sound_speed"] = (16.0 if args.sound_speed is None else
                           None if args.sound_speed == 0 else args.sound_speed)
    over["asymptote"] = args.asymptote
    # the bed-normal gravity: --compression 0 is full gravity (the record's)
    over["compression_sound_speed"] = (None if args.compression == 0 else args.compression)
    settings = EnsembleSettings(dp=0.004, **{"duration": 30.0, "window": 5.0, **over})
    if args.warm:  # compile first (a 3 s run of the same buckets and chunks: the chunk is
        # min(settings.chunk, window / 5), so the window stays >= 5 chunks), so that the timing
        # is the runs' own work: member-steps per CPU-second without compilation
        import dataclasses

        short = dataclasses.replace(settings, duration=3.0,
                                    window=min(settings.window, 2.5))
        assert min(short.chunk, short.window / 5) == min(settings.chunk, settings.window / 5)
        run_ensemble(calibrate2d.specs_at(profiles, rd), short,
                     sphere_diameter=profiles[0].sphere_diameter, label=args.name + " warm-up",
                     log=None)
    wall, cpu = time.perf_counter(), time.process_time()
    stage = run_ensemble(calibrate2d.specs_at(profiles, rd), settings,
                         sphere_diameter=profiles[0].sphere_diameter,
                         workdir=args.workdir and os.path.join(args.workdir, args.name),
                         label=args.name)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    slopes = column_slopes(profiles, settings, rd)
    rows = []
    for i, (p, r, s) in enumerate(zip(profiles, rd, slopes, strict=True)):
        summ = stage.summary(i)
        u_ref = float(rec[p.test_id]["U_model"])
        rows.append({"test_id": p.test_id, "R_d_run": r, "U": summ["U"], "U_ref": u_ref,
                     "dU_rel": summ["U"] / u_ref - 1, "dUdR_column": s,
                     "dR_rel": (summ["U"] - u_ref) / s / r,
                     "members_ok": summ["members_ok"], "U_spread": summ["U_spread"],
                     "series_t": [float(x) for x in stage.series[i]["t"]],
                     "series_u": np.asarray(stage.series[i]["u"], float).tolist(),
                     "bulk": np.asarray(stage.bulk[i], float).tolist(),
                     "steps": np.asarray(stage.steps[i]).tolist(),
                     "sound_speed": float(stage.sound_speed[i]),
                     "asymptote": np.asarray(stage.asymptote[i], float).tolist(),
                     "asymptote_err": np.asarray(stage.asymptote_err[i],
                                                 float).tolist()})
        print(f"{p.test_id}: U = {summ['U']:.5f} (record {u_ref:.5f},"
              f" {100 * rows[-1]['dU_rel']:+.3f} %), R_d moves"
              f" {100 * rows[-1]['dR_rel']:+.3f} %", flush=True)
    out = {"name": args.name, "settings": over, "tests": tests, "wall": wall, "cpu": cpu,
           "warm": bool(args.warm), "rows": rows}
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, f"{args.name}.json"), "w") as f:
        json.dump(out, f, indent=1)
    print(f"{args.name}: {len(tests)} tests, wall {wall:.0f} s, CPU {cpu:.0f} s")


def report():
    """results/calibration_cost.txt and .png: per variant the CPU-s per test of the stage and
    the largest |dR_d| over its tests against the recorded (today's) settings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines, pts = [], []
    for fn in sorted(os.listdir(OUT)):
        if not fn.endswith(".json"):
            continue
        with open(os.path.join(OUT, fn)) as f:
            d = json.load(f)
        dr = np.array([r["dR_rel"] for r in d["rows"]])
        du = np.array([r["dU_rel"] for r in d["rows"]])
        worst = d["rows"][int(np.argmax(np.abs(dr)))]["test_id"]
        per_test = d["cpu"] / len(d["rows"])
        steps = sum(sum(r.get("steps", [])) for r in d["rows"])
        rate = f"{steps / d['cpu']:9.0f}" if steps else "        -"
        lines.append(f"{d['name']:14s} {json.dumps(d['settings']):58s} {len(dr):2d}"
                     f" {per_test:8.1f} {rate} {100 * np.max(np.abs(du)):7.3f}"
                     f" {100 * np.max(np.abs(dr)):7.3f} {100 * np.mean(dr):+7.3f}  {worst}")
        pts.append((d["name"], per_test, 100 * np.max(np.abs(dr)), len(dr)))
    # the full calibrations at the defaults, against the record's R_d (their 2D stages' CPU),
    # and the record itself (the reference: no change by definition; its CPU beside a long job)
    rec = record()
    ref_cpu = float(next(iter(rec.values()))["cpu_2d"]) / len(rec)
    lines.append(f"{'record':14s} {'issue 26: c_0 16 m/s, 30 s, window 5 s (the reference)':58s}"
                 f" {len(rec):2d} {ref_cpu:8.1f}         - {'-':>7s} {0.0:7.3f} {0.0:+7.3f}")
    pts.append(("issue 26 record (reference, at 0)", ref_cpu, 0.0, len(rec)))
    for name in ("calibration_2d_4mm_issue27",):
        path = os.path.join(HERE, "results", name, "calibration.csv")
        if not os.path.exists(path):
            continue
        with open(path) as f:
            rows = list(csv.DictReader(f))
        dr = np.array([float(r["R_d"]) / float(rec[r["test_id"]]["R_d"]) - 1 for r in rows])
        per_test = float(rows[0]["cpu_2d"]) / len(rows)
        worst = rows[int(np.argmax(np.abs(dr)))]["test_id"]
        steps = sum(int(r.get("member_steps") or 0) for r in rows)
        rate = f"{steps / float(rows[0]['cpu_2d']):9.0f}" if steps else "        -"
        lines.append(f"{name:14s} {'jaxsph calibrate --model sph --dp 0.004 (the defaults)':58s}"
                     f" {len(dr):2d} {per_test:8.1f} {rate} {'-':>7s}"
                     f" {100 * np.max(np.abs(dr)):7.3f} {100 * np.mean(dr):+7.3f}  {worst}")
        pts.append(("calibrate (defaults)", per_test, 100 * np.max(np.abs(dr)), len(dr)))
    head = (f"{'name':14s} {'settings (others: the record: c_0 16 m/s, 30 s, window 5 s)':58s}"
            f" {'n':>2s} {'CPU-s/t':>8s} {'m-step/s':>9s} {'max|dU|%':>7s} {'max|dR|%':>7s}"
            f" {'mean dR%':>7s}  worst")
    text = "\n".join([head] + lines)
    print(text)
    with open(os.path.join(HERE, "results", "calibration_cost.txt"), "w") as f:
        f.write(text + "\n")
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, x, y, n in pts:
        ax.plot(x, max(y, 1e-3), "o", color="C0" if n == 12 else "C1")
        ax.annotate(name, (x, max(y, 1e-3)), fontsize=7, xytext=(3, 3),
                    textcoords="offset points")
    ax.axhline(0.5, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("CPU-s per test of one 2D stage (3 members; 1 for the orange 2-test runs)")
    ax.set_ylabel("largest |R_d change| vs c_0 = 16 m/s, 30 s [%]")
    ax.set_title("2D calibration at 4 mm: what each cost lever buys (dashed: the 0.5 % goal)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "results", "calibration_cost.png"), dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name")
    ap.add_argument("--tests", nargs="*")
    ap.add_argument("--sound-speed", type=float)
    ap.add_argument("--cfl", type=float)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--members", type=int)
    ap.add_argument("--window", type=float)
    ap.add_argument("--asymptote", action="store_true")
    ap.add_argument("--compression", type=float, default=0.0,
                    help="EnsembleSettings.compression_sound_speed (0: None, full gravity)")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--warm", action="store_true",
                    help="time the stage after a 3 s run that compiles its programs")
    ap.add_argument("--report", action="store_true")
    args = ap.parse_args(argv)
    if args.report:
        report()
    else:
        run(args)


if __name__ == "__main__":
    main()
