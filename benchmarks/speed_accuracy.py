"""Speed against accuracy: each model level's CPU cost per test and its error against the
converged model, on the twelve flume tests, with the calibration's own code.

    python benchmarks/speed_accuracy.py ladder continuum lattice:0.004 lattice:0.003 \\
        lattice:0.002 lattice:0.001                       # the reference and the columns
    python benchmarks/speed_accuracy.py 2d:0.005 2d:0.004 2d:0.003 2d:0.002   # the 2D solver
    python benchmarks/speed_accuracy.py cal2d:0.005       # a calibrated 2D R_d no record has
    python benchmarks/speed_accuracy.py cal2d:0.003
    python benchmarks/speed_accuracy.py 2d30:0.004        # 30 s runs at c_0 = 16 m/s
    python benchmarks/speed_accuracy.py 2d64:0.004 --tests S004H50,S002H80   # in float64
    python benchmarks/speed_accuracy.py check2d:0.004 --tests S004H40,S002H80  # one 2D path
    python benchmarks/speed_accuracy.py --report   # chart, summary, jaxsph/data/fidelity.json
    python benchmarks/speed_accuracy.py --quick           # two tests against the committed rows

Each step writes its rows as soon as it ends (OUT/rows.csv, default
benchmarks/results/speed_accuracy/; a step run again replaces its own rows), so that one step at
a time fits a shared CPU and nothing finished is lost.

**Reference: the converged model.** Per test, at the R_d of the shipped calibration
(`jaxsph/data/calibrated.json`, the lattice column at 2 mm, crest datum, bulk loss): U_ref, the
continuum column's U (the d_p -> 0 limit of the lattice column), and R_ref, the resolution
ladder's d_p -> 0 limit of R_d (`calibration.resolution.ladder`: the lattice column calibrated at
4, 3, 2 and 1 mm, a line through them). Each level's errors: U at the shipped R_d against U_ref,
and its calibrated R_d (what a user gets by calibrating at that level) against R_ref.

**Levels.** `continuum` and `lattice:DP` are the calibration's `ColumnModel` (the ladder's own
configurations; their calibrated R_d are the ladder's). `2d:DP` runs the 2D solver through
`calibration.run_ensemble` at `calibration.ensemble.DEFAULT_SETTINGS` with d_p = DP and one
member (a setting varied on purpose: the calibration's three members differ by under 0.01 % in
U and would triple the cost); `2d30:DP` the same at the settings before the calibration's
(30 s, the last 5 s averaged, c_0 = 16 m/s with full gravity, no asymptote fit); `2d64:DP` in
float64 (not in fidelity.json: `jaxsph run` and `calibrate` choose no width). A 2D level's
calibrated R_d is `calibration.calibrate_2d` at DEFAULT_SETTINGS (three members), from the record
named in RECORDS or from a `cal2d:DP` step.

**Cost.** CPU seconds of this process (user + system) per test, a point's tests run as one
batch: cold, the first evaluation after `jax.clear_caches()` (compilation included); warm, the
same evaluation again (columns; 2D steps with --warm), else cold less the wall seconds JAX
reports compiling: on a shared CPU a lower bound (at 4 mm 4.0 against 7.2 run again).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import json
import os
import platform
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_rows  # noqa: E402

OUT = "benchmarks/results/speed_accuracy"
QUICK_TESTS = ("S004H50", "S002H80")
QUICK_STEPS = ("ladder", "continuum", "lattice:0.004", "2d:0.005", "cal2d:0.005")
# the 2D calibrations already made with today's defaults (or, for 2d30, with the settings
# before): (kind, d_p) -> (calibration.csv, what it was made with)
RECORDS = {
    ("2d", 0.004): ("benchmarks/results/calibration_2d_4mm_compile/calibration.csv",
                    "jaxsph calibrate --model sph --dp 0.004, code at 13b0191"),
    ("2d", 0.002): ("benchmarks/results/calibration_2d_2mm_compile/calibration.csv",
                    "jaxsph calibrate --model sph --dp 0.002, code at 13b0191"),
    ("2d30", 0.004): ("benchmarks/results/calibration_2d_4mm_crest/calibration.csv",
                      "jaxsph calibrate --model sph --dp 0.004, code at e932d49 (30 s, c_0 = 16)"),
}
U_TOL, RD_TOL = 0.005, 0.01  # --quick: the committed rows reproduced within these


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class CompileClock:
    """Wall seconds JAX spends tracing, lowering and compiling (its monitoring events)."""

    EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
              "/jax/core/compile/jaxpr_to_mlir_module_duration",
              "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        import jax

        self.total = 0.0
        jax.monitoring.register_event_duration_secs_listener(self._hear)

    def _hear(self, event, duration, **_):
        if event in self.EVENTS:
            self.total += duration


def _settings(kind: str, dp: float, members: int = 1):
    from calibration.ensemble import DEFAULT_SETTINGS

    s = dataclasses.replace(DEFAULT_SETTINGS, dp=dp, members=members)
    if kind == "2d30":  # the settings before the calibration's (docs/results.md, cost)
        s = dataclasses.replace(s, duration=30.0, window=5.0, sound_speed=16.0,
                                compression_sound_speed=None, asymptote=False)
    elif kind == "2d64":
        s = dataclasses.replace(s, dtype="float64")
    elif kind != "2d":
        raise ValueError(f"unknown 2D level {kind!r}; expected 2d, 2d30 or 2d64")
    return s


def _profiles(tests, dp=None):
    """The tests' reconstructions, less those with too few particle rows at d_p."""
    from calibration.data import reconstructions
    from calibration.models import check_rows

    out = []
    for p in reconstructions(tests):
        try:
            if dp is not None:
                check_rows([p], dp)
            out.append(p)
        except ValueError as e:
            print(f"  {p.test_id} left out at d_p = {dp} m: {e}")
    return out


def _shipped_rd(profiles) -> np.ndarray:
    from jaxsph.cases import calibrated_rd

    return np.array([calibrated_rd(p.test_id) for p in profiles])


def _read(path) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _store(out, name, rows, step):
    """Replaces `step`'s rows of OUT/name with these (the others kept)."""
    path = os.path.join(out, name)
    kept = [r for r in _read(path) if r["step"] != step]
    write_rows(path, kept + rows)
    print(f"  wrote {len(rows)} rows of {step} to {path}")


def _by_test(out, name, step, key) -> dict:
    return {r["test_id"]: float(r[key]) for r in _read(os.path.join(out, name))
            if r["step"] == step and r[key] not in ("", "nan")}


def step_ladder(tests, out):
    """The resolution ladder (the calibration's own, bulk loss): each rung's and the continuum
    column's calibrated R_d, and the d_p -> 0 limit R_ref."""
    import jax

    from calibration.resolution import ladder

    profiles = _profiles(tests)
    jax.clear_caches()
    c0 = _cpu()
    res = ladder(profiles, loss="bulk", log=print)
    cpu = (_cpu() - c0) / len(profiles)
    ship = _shipped_rd(profiles)
    rows = []
    for i, p in enumerate(profiles):
        row = {"step": "ladder", "test_id": p.test_id, "rd_shipped": ship[i],
               "rd_continuum": res.continuum[i], "rd_ref": res.limit[i],
               "rd_ref_err": res.limit_err[i], "cpu_s_per_test": cpu}
        row.update({f"rd_lattice_{1e3 * d:g}mm": res.lattice[i, j]
                    for j, d in enumerate(res.dps)})
        rows.append(row)
        # the shipped calibration is this ladder's 2 mm rung: a difference means it is stale
        print(f"  {p.test_id}: shipped R_d / ladder at 2 mm - 1 ="
              f" {ship[i] / res.at(i, 0.002) - 1:+.2e}")
    _store(out, "ladder.csv", rows, "ladder")


def _column_model(level, dp, profiles):
    from calibration.models import ColumnModel, column_depth
    from calibration.resolution import LADDER, rung_configs
    from jaxsph.columns import ColumnConfig

    if level == "continuum":  # as the ladder's continuum column
        return ColumnModel(ColumnConfig(model="continuum", dp=0.002,
                                        max_depth=column_depth(profiles)))
    return ColumnModel(rung_configs(profiles, sorted({*LADDER, dp}))[dp])


def step_column(level, dp, tests, out):
    """U of a column at the shipped R_d, cold and warm."""
    import jax

    from calibration.losses import loss_weights
    from calibration.models import make_targets

    profiles = _profiles(tests, None if level == "continuum" else dp)
    model = _column_model(level, dp, profiles)
    model.check(profiles)
    rd = _shipped_rd(profiles)
    targets = make_targets(profiles)
    clock = CompileClock()
    jax.clear_caches()
    times = []
    for _ in range(2):
        c0, k0 = _cpu(), clock.total
        ev = model.evaluate(rd, targets, loss_weights("bulk"))
        times.append((_cpu() - c0, clock.total - k0))
    u = np.asarray(ev.metrics["U_model"], float)
    n = len(profiles)
    name = "continuum" if level == "continuum" else f"lattice:{dp:g}"
    rows = [{"step": name, "level": level, "dp": "" if level == "continuum" else dp,
             "test_id": p.test_id, "rd": rd[i], "U": u[i], "U_data": p.bulk_velocity,
             "ok": bool(ev.ok[i]), "cpu_cold": times[0][0] / n, "cpu_warm": times[1][0] / n,
             "compile_s": times[0][1] / n, "tests_in_batch": n}
            for i, p in enumerate(profiles)]
    _store(out, "rows.csv", rows, name)


def step_2d(kind, dp, tests, out, warm=False):
    """U of the 2D solver at the shipped R_d through the calibration's ensemble (warm: run it
    again, its programs compiled, for the warm cost)."""
    import jax

    from calibration import run_ensemble
    from jaxsph.runner import ChannelSpec

    profiles = _profiles(tests, dp)
    rd = _shipped_rd(profiles)
    specs = [ChannelSpec.from_case(p.test_id, rd=float(r)) for p, r in zip(profiles, rd,
                                                                              strict=True)]
    s = _settings(kind, dp)
    clock = CompileClock()
    jax.clear_caches()
    c0 = _cpu()
    res = run_ensemble(specs, s, log=print, label=f"{kind}:{dp:g}")
    cpu, comp = _cpu() - c0, clock.total
    if warm:
        c0 = _cpu()
        run_ensemble(specs, s, log=None)
        cpu_warm, how = _cpu() - c0, "run again"
    else:
        cpu_warm, how = cpu - comp, "cold less compilation (a lower bound)"
    n = len(profiles)
    name = f"{kind}:{dp:g}"
    rows = [{"step": name, "level": "2d-periodic", "dp": dp, "test_id": p.test_id, "rd": rd[i],
             "U": res.summary(i)["U"], "U_data": p.bulk_velocity,
             "ok": bool(res.ok[i].all()), "cpu_cold": cpu / n, "cpu_warm": cpu_warm / n,
             "warm_is": how, "compile_s": comp / n, "tests_in_batch": n, "members": s.members,
             "sim_time": s.duration, "window": s.window,
             "sound_speed": float(res.sound_speed[i]), "asymptote": s.asymptote,
             "asymptote_correction": res.summary(i)["asymptote"],
             "asymptote_err": res.summary(i)["asymptote_err"]}
            for i, p in enumerate(profiles)]
    _store(out, "rows.csv", rows, name)


def step_cal2d(dp, tests, out):
    """The 2D calibration at DEFAULT_SETTINGS and d_p (calibration.calibrate_2d, bulk loss)."""
    import jax

    from calibration import calibrate_2d
    from calibration.ensemble import DEFAULT_SETTINGS

    profiles = _profiles(tests, dp)
    jax.clear_caches()
    c0 = _cpu()
    results = calibrate_2d(profiles, dataclasses.replace(DEFAULT_SETTINGS, dp=dp), log=print)
    cpu = (_cpu() - c0) / len(profiles)
    name = f"cal2d:{dp:g}"
    rows = [{"step": name, "test_id": r.profile.test_id, "R_d": r.rd,
             "U_model": r.metrics["U_model"], "U_data": r.metrics["U_data"], "ok": r.ok,
             "cpu_s_per_test": cpu, "note": r.note} for r in results]
    _store(out, "calibrated_2d.csv", rows, name)


def step_check2d(dp, tests, out):
    """The study's 2D path against the calibration's own runs: run_ensemble at DEFAULT_SETTINGS
    (three members) at the R_d of each test's reported run in the 2D calibration record at d_p,
    its U against the record's U_model."""
    from calibration import run_ensemble
    from calibration.ensemble import DEFAULT_SETTINGS
    from jaxsph.runner import ChannelSpec

    record = {r["test_id"]: r for r in _read(RECORDS[("2d", dp)][0])}
    profiles = [p for p in _profiles(tests, dp) if p.test_id in record]
    specs = [ChannelSpec.from_case(p.test_id, rd=float(record[p.test_id]["R_d_run"]))
             for p in profiles]
    res = run_ensemble(specs, dataclasses.replace(DEFAULT_SETTINGS, dp=dp), log=print,
                       label=f"check2d:{dp:g}")
    name = f"check2d:{dp:g}"
    rows = []
    for i, p in enumerate(profiles):
        u, ref = res.summary(i)["U"], float(record[p.test_id]["U_model"])
        rows.append({"step": name, "test_id": p.test_id, "R_d_run": specs[i].rd, "U_study": u,
                     "U_calibration": ref, "difference": u / ref - 1,
                     "record": RECORDS[("2d", dp)][0]})
        print(f"  {p.test_id}: study {u:.6f}, calibration record {ref:.6f}"
              f" ({100 * (u / ref - 1):+.4f} %)")
    _store(out, "check_2d.csv", rows, name)


def calibrated(kind, dp, out) -> tuple[dict, str]:
    """{test: calibrated R_d} of a level and where it comes from."""
    if kind in ("continuum", "lattice"):
        key = "rd_continuum" if kind == "continuum" else f"rd_lattice_{1e3 * dp:g}mm"
        return _by_test(out, "ladder.csv", "ladder", key), "the resolution ladder (ladder.csv)"
    made = _by_test(out, "calibrated_2d.csv", f"cal2d:{dp:g}", "R_d") if kind == "2d" else {}
    if made:
        return made, f"calibrate_2d at d_p = {dp:g} m (calibrated_2d.csv)"
    if (kind, dp) in RECORDS:
        path, how = RECORDS[(kind, dp)]
        return {r["test_id"]: float(r["R_d"]) for r in _read(path)}, f"{path} ({how})"
    return {}, "none"


def summarise(out) -> list[dict]:
    """Per point: the errors against the reference, per test and their band, and the cost."""
    rows = _read(os.path.join(out, "rows.csv"))
    u_ref = {r["test_id"]: float(r["U"]) for r in rows if r["step"] == "continuum"}
    rd_ref = _by_test(out, "ladder.csv", "ladder", "rd_ref")
    points = []
    for step in dict.fromkeys(r["step"] for r in rows):
        mine = [r for r in rows if r["step"] == step]
        kind, _, dp = step.partition(":")
        dp = float(dp) if dp else None
        rd_cal, rd_from = calibrated(kind, dp, out)
        u_err = [float(r["U"]) / u_ref[r["test_id"]] - 1 for r in mine if r["test_id"] in u_ref]
        rd_err = [rd_cal[t] / rd_ref[t] - 1 for t in (r["test_id"] for r in mine)
                  if t in rd_cal and t in rd_ref]
        u_data = [float(r["U"]) / float(r["U_data"]) - 1 for r in mine]
        first = mine[0]
        points.append({
            "step": step, "level": first["level"], "dp": first["dp"], "tests": len(mine),
            "u_err": u_err, "rd_err": rd_err, "rd_tests": len(rd_err), "rd_from": rd_from,
            "u_err_max": float(np.max(np.abs(u_err))), "u_err_lo": float(np.min(u_err)),
            "u_err_hi": float(np.max(u_err)),
            "rd_err_max": float(np.max(np.abs(rd_err))) if rd_err else float("nan"),
            "rd_err_lo": float(np.min(rd_err)) if rd_err else float("nan"),
            "rd_err_hi": float(np.max(rd_err)) if rd_err else float("nan"),
            "u_data_lo": float(np.min(u_data)), "u_data_hi": float(np.max(u_data)),
            "cpu_cold": float(np.mean([float(r["cpu_cold"]) for r in mine])),
            "cpu_warm": float(np.mean([float(r["cpu_warm"]) for r in mine])),
            "row": first})
    return points


def _label(p) -> str:
    kind = p["step"].split(":")[0]
    dp = f" {1e3 * float(p['dp']):g} mm" if p["dp"] else ""
    name = {"continuum": "continuum column", "lattice": "lattice column"}.get(kind, "2D solver")
    return name + dp + {"2d30": ", 30 s at c0 = 16", "2d64": ", float64"}.get(kind, "")


def chart(points, path):
    """One figure: each point's U error and R_d error (mean, bar: the tests' range) against its
    CPU-s per test, cold (filled) and warm (open)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5), sharex=True)
    colours = {"continuum": "k", "lattice": "tab:blue", "2d": "tab:red", "2d30": "tab:orange",
               "2d64": "tab:purple"}
    markers = {None: "o", 0.005: "v", 0.004: "s", 0.003: "^", 0.002: "D", 0.001: "P"}
    for ax, key, what in ((axes[0], "u_err", "U at the shipped R_d / U_ref - 1"),
                          (axes[1], "rd_err", "calibrated R_d / R_ref - 1")):
        for p in points:
            if not p[key]:
                continue
            c = colours[p["step"].split(":")[0]]
            m = markers[float(p["dp"]) if p["dp"] else None]
            lo, hi, mean = 100 * min(p[key]), 100 * max(p[key]), 100 * float(np.mean(p[key]))
            for x, face, label in ((p["cpu_cold"], c, _label(p)), (p["cpu_warm"], "white", None)):
                ax.plot([x, x], [lo, hi], color=c, lw=1.2, alpha=0.6)
                ax.plot([x], [mean], m, color=c, mfc=face, ms=7, label=label)
            ax.plot([p["cpu_warm"], p["cpu_cold"]], [mean, mean], ":", color=c, lw=0.8)
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("CPU-s per test (filled: cold, with compilation; open: warm)")
        ax.set_ylabel(f"{what} [%]")
        ax.grid(alpha=0.3)
    axes[0].set_title("U against the continuum column at the same R_d\n(mean; bar: the tests'"
                      " range)", fontsize=10)
    axes[1].set_title("the level's calibrated R_d against the ladder's d_p -> 0 limit\n(mean;"
                      " bar: the tests' range)", fontsize=10)
    axes[1].legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    print(f"  wrote {path}")


def code_defaults() -> dict:
    from jaxsph.fidelity import code_defaults as defaults

    return defaults()


def fidelity_table(points, out) -> dict:
    """jaxsph/data/fidelity.json: one entry per point (jaxsph/fidelity.py reads it)."""
    entries = []
    for p in points:
        kind = p["step"].split(":")[0]
        if kind == "2d64":
            continue
        e = {"level": p["level"], "dp": float(p["dp"]) if p["dp"] else 0.002,
             "cpu_s_per_test": p["cpu_cold"], "cpu_s_per_test_warm": p["cpu_warm"],
             "error_bound": p["u_err_max"], "u_error_range": [p["u_err_lo"], p["u_err_hi"]],
             "tests": p["tests"]}
        if p["rd_err"]:
            e.update(rd_error_bound=p["rd_err_max"], rd_error_range=[p["rd_err_lo"],
                                                                     p["rd_err_hi"]],
                     rd_tests=p["rd_tests"], rd_from=p["rd_from"])
        e["cpu_s_per_test_warm_is"] = p["row"].get("warm_is") or (
            "cold less compilation (a lower bound)" if kind.startswith("2d") else "run again")
        if kind in ("2d", "2d30"):
            s = _settings(kind, float(p["dp"]))
            e.update(columns=s.columns, sph_scheme=s.scheme,
                     scheme=f"{s.integrator} C={s.cfl:g}", sim_time=s.duration,
                     window=s.window, members=s.members,
                     sound_speed="rule" if s.sound_speed is None else s.sound_speed,
                     compression_sound_speed=s.compression_sound_speed, asymptote=s.asymptote,
                     init="column")
        entries.append(e)
    finest = min((p for p in points if p["level"] == "lattice"), key=lambda p: float(p["dp"]))
    check = (f"the lattice column at {1e3 * float(finest['dp']):g} mm is within"
             f" {100 * finest['u_err_lo']:+.2f} to {100 * finest['u_err_hi']:+.2f} % of it in U"
             f" over {finest['tests']} tests")
    return {
        "source": f"python benchmarks/speed_accuracy.py --report (from {out}/rows.csv)",
        "measured": f"{datetime.date.today()}, {platform.machine()} CPU; the rows, their commands"
                    f" and code: {out}/SOURCE.md",
        "defaults": code_defaults(),
        "reference": "the converged model of each test at its shipped R_d"
                     " (jaxsph/data/calibrated.json): in U the continuum column, in R_d the"
                     " resolution ladder's d_p -> 0 limit",
        "reference_check": check,
        "error": "error_bound: max over the tests of |U / U_ref - 1|, U over H above the datum at"
                 " the shipped R_d",
        "rd_error": "rd_error_bound: max over the tests of |R_d,cal / R_ref - 1|, R_d,cal the"
                    " level's own calibrated R_d (bulk loss)",
        "levels": entries,
    }


def report(out):
    points = summarise(out)
    chart(points, os.path.join(out, "speed_accuracy.png"))
    summary = [{"point": p["step"], "label": _label(p), "tests": p["tests"],
                "U_err_lo": p["u_err_lo"], "U_err_hi": p["u_err_hi"],
                "U_err_max": p["u_err_max"], "rd_tests": p["rd_tests"],
                "rd_err_lo": p["rd_err_lo"], "rd_err_hi": p["rd_err_hi"],
                "rd_err_max": p["rd_err_max"], "U_vs_data_lo": p["u_data_lo"],
                "U_vs_data_hi": p["u_data_hi"], "cpu_cold_per_test": p["cpu_cold"],
                "cpu_warm_per_test": p["cpu_warm"], "rd_from": p["rd_from"]} for p in points]
    write_rows(os.path.join(out, "summary.csv"), summary)
    for s in summary:
        print(f"  {s['label']:34s} {s['tests']:2d} tests  U {100 * s['U_err_lo']:+.2f} .."
              f" {100 * s['U_err_hi']:+.2f} %  R_d {100 * s['rd_err_lo']:+.2f} .."
              f" {100 * s['rd_err_hi']:+.2f} % ({s['rd_tests']})  CPU-s/test cold"
              f" {s['cpu_cold_per_test']:.3g} warm {s['cpu_warm_per_test']:.3g}")
    with open("jaxsph/data/fidelity.json", "w") as f:
        json.dump(fidelity_table(points, out), f, indent=1)
        f.write("\n")
    print("  wrote jaxsph/data/fidelity.json")


def run_step(step, tests, out, warm=False):
    kind, _, dp = step.partition(":")
    dp = float(dp) if dp else None
    t0 = time.perf_counter()
    print(f"{step}: {len(tests)} tests")
    if kind == "ladder":
        step_ladder(tests, out)
    elif kind == "continuum":
        step_column("continuum", None, tests, out)
    elif kind == "lattice":
        step_column("lattice", dp, tests, out)
    elif kind in ("2d", "2d30", "2d64"):
        step_2d(kind, dp, tests, out, warm)
    elif kind == "cal2d":
        step_cal2d(dp, tests, out)
    elif kind == "check2d":
        step_check2d(dp, tests, out)
    else:
        raise SystemExit(f"unknown step {step!r}; expected ladder, continuum, lattice:DP, 2d:DP,"
                         " 2d30:DP, 2d64:DP, cal2d:DP or check2d:DP")
    print(f"{step}: {time.perf_counter() - t0:.0f} s wall")


def quick(committed):
    """Two tests, against the committed rows: U within U_TOL, R_d within RD_TOL."""
    out = os.path.join("/tmp", f"speed_accuracy_quick_{os.getpid()}")
    c0 = _cpu()
    for step in QUICK_STEPS:
        run_step(step, list(QUICK_TESTS), out)
    bad = 0
    print(f"--quick against {committed} (U within {100 * U_TOL:g} %, R_d within"
          f" {100 * RD_TOL:g} %):")
    for name, step, key, tol in (("rows.csv", "continuum", "U", U_TOL),
                                 ("rows.csv", "lattice:0.004", "U", U_TOL),
                                 ("rows.csv", "2d:0.005", "U", U_TOL),
                                 ("ladder.csv", "ladder", "rd_ref", RD_TOL),
                                 ("ladder.csv", "ladder", "rd_lattice_4mm", RD_TOL),
                                 ("calibrated_2d.csv", "cal2d:0.005", "R_d", RD_TOL)):
        new, old = _by_test(out, name, step, key), _by_test(committed, name, step, key)
        for t in QUICK_TESTS:
            if t not in old:
                print(f"  {step:14s} {key:15s} {t}: no committed row")
                bad += 1
                continue
            d = new[t] / old[t] - 1
            ok = abs(d) <= tol
            bad += not ok
            print(f"  {step:14s} {key:15s} {t}: {new[t]:.6g} against {old[t]:.6g}"
                  f" ({100 * d:+.3f} %) {'ok' if ok else 'DIFFERS'}")
    print(f"--quick: {_cpu() - c0:.0f} CPU-s; {'all reproduced' if not bad else f'{bad} differ'}")
    return 1 if bad else 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("steps", nargs="*", help="ladder, continuum, lattice:DP, 2d:DP, 2d30:DP,"
                                             " 2d64:DP, cal2d:DP, check2d:DP (in order)")
    ap.add_argument("--tests", default=None, help="comma-separated test ids (default: all twelve)")
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--warm", action="store_true",
                    help="2D steps: run each ensemble twice, the second for the warm CPU-s")
    ap.add_argument("--report", action="store_true", help="chart, summary.csv, fidelity.json")
    ap.add_argument("--quick", action="store_true",
                    help=f"{', '.join(QUICK_STEPS)} on {', '.join(QUICK_TESTS)}, compared with"
                         " the committed rows under --out")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)  # as jaxsph calibrate: columns in float64
    if args.quick:
        return quick(args.out)
    from jaxsph.cases import flume_cases

    tests = (args.tests.split(",") if args.tests else [c.test_id for c in flume_cases()])
    for step in args.steps:
        run_step(step, tests, args.out, args.warm)
    if args.report:
        report(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
