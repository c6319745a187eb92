"""Speed against accuracy: every model level at several resolutions, on the flume tests.

    python benchmarks/speed_accuracy.py --levels continuum,lattice --dps 0.005,0.004,0.003,0.002
    python benchmarks/speed_accuracy.py --levels 2d-periodic --dps 0.005,0.004 --time 40 \
        --window 5 --length 2 --integrator leapfrog --cfl 1 --append   # twelve tests, 52 min
    python benchmarks/speed_accuracy.py --levels 2d-periodic --tests S002H60 --dps 0.003,0.002 \
        --time 40 --window 5 --length 2 --integrator leapfrog --cfl 1 --append
    # then, one test at a time, --time 80 for every run that failed the steady test at 40 s
    python benchmarks/speed_accuracy.py --levels 2d-periodic --dps 0.004 --time 8 --window 4 \
        --columns 10 --calibration-runs --append --out benchmarks/results/speed_accuracy_consistent
        # the 2D calibration's runs as a point (c_0 rule, 8 s corrected to their asymptote)
    python benchmarks/speed_accuracy.py --report          # chart + table from what was measured

(The measured results in benchmarks/results were made this way, together with older 6 to 10 s
runs of the spec's predictor-corrector, which stay in the table as transients.)

Each (level, d_p, L/H) configuration runs in its own Python process (so that its wall time, its
compilations and its peak memory are its own) on the tests given, all tests of one configuration
as one vmapped batch, every test at the R_d of `jaxsph/data/calibrated.json` (the default
calibration). Recorded per test: the wall time (compilation included: that is what a user waits
for), particle-steps, the process's peak resident memory, the depth-mean velocity U, its error
against the measured U, the velocity MAE against the test's log-law reconstruction (not a
measured profile: the only public measurement is U), and a linearised calibrated R_d,

    R_cal = R_d + (U_meas - U_model) / (dU/dR_d),

with dU/dR_d the lattice column's exact implicit derivative at the same d_p (a linearisation: a
full 2D calibration of twelve tests is beyond this CPU). The 2D runs start from the lattice
column's steady profile at the same d_p and R_d, run --time seconds and average the last
--window seconds; the spec's 2 % steady test on successive --window windows is recorded.

Levels: continuum (finite-volume column), lattice (SPH lattice column), 2d-periodic (the particle
solver, periodic ends, domain length --length x H), 2d-inflow-outflow (open ends, one test per
process). Rows go to speed_accuracy.csv under --out (--append adds to it); --report draws
speed_accuracy.png (error against cost, Pareto front marked) and writes the aggregate table
speed_accuracy_summary.csv and the error bounds of `--fidelity auto` (jaxsph/data/fidelity.json).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

LEVELS = ("continuum", "lattice", "2d-periodic", "2d-inflow-outflow")
FIELDS = ("test_id", "level", "dp", "length_over_h", "columns", "sph_scheme", "scheme", "sim_time",
          "wall_s", "cpu_s", "particles", "particle_steps", "peak_rss_mb", "rd", "U_model",
          "U_data", "U_rel_error", "mae", "mae_rel", "dudrd", "rd_cal", "steady", "status")


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_s() -> float:
    """CPU seconds of this process so far (user + system): the cost measure that the shared,
    noisy machine disturbs least (wall time is recorded too)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _column_sensitivity(specs, dp):
    """dU/dR_d of the lattice column per test (exact implicit derivative) and its U."""
    import jax
    import jax.numpy as jnp

    from jaxsph import columns
    from jaxsph.state import make_params

    cfg = columns.ColumnConfig(model="lattice", dp=dp, max_depth=max(s.depth for s in specs))
    base = make_params(rd=[s.rd for s in specs], slope=[s.slope for s in specs],
                       depth=[s.depth for s in specs], length=[4 * s.depth for s in specs],
                       mass=np.ones(len(specs)), sphere_diameter=0.024,
                       body_force=np.zeros((len(specs), 2)))

    def ubar(rd):
        prof = columns.steady_profile(base._replace(rd=rd), cfg)
        return columns.depth_mean_velocity(prof)

    rd = jnp.asarray(base.rd)
    u, vjp = jax.vjp(ubar, rd)
    (g,) = vjp(jnp.ones_like(u))  # members are independent: the VJP of ones is the diagonal
    return np.asarray(g, float)


def _accuracy(spec, z, u):
    """U error, MAE and relative MAE of a model profile against the test's reconstruction."""
    from calibration.data import reconstruction

    ref = reconstruction(spec.test_id)
    ok = np.isfinite(u)
    u_at = np.interp(ref.z, np.asarray(z)[ok], np.asarray(u)[ok])
    mae = float(np.mean(np.abs(u_at - ref.u)))
    return mae, mae / spec.bulk_velocity


def _run_columns(level, specs, dp, scheme="consistent"):
    """The column level's steady profiles; the lattice column is that of the 2D `scheme`."""
    from jaxsph.runner import run_columns

    t0 = time.perf_counter()
    res = run_columns(specs, model=level, dp=dp, scheme=scheme)
    wall = time.perf_counter() - t0
    p = res["profiles"]
    rows = []
    for i, (s, summ) in enumerate(zip(specs, res["summaries"], strict=True)):
        m = p["mask"][i].astype(bool)
        mae, mae_rel = _accuracy(s, p["z"][i][m], p["u"][i][m])
        rows.append({"U_model": summ["U_model"], "mae": mae, "mae_rel": mae_rel,
                     "steady": summ["steady"], "status": summ["status"],
                     "particles": int(m.sum()), "particle_steps": 0, "wall_s": wall / len(specs),
                     "sim_time": 0.0})
    return rows


def _run_2d(level, specs, dp, duration, window, length_factor, integrator="predictor-corrector",
            cfl=0.25, perturb=0.0, sph_scheme="consistent", columns=None):
    """The 2D runs of `specs` as one batch (see the module docstring); perturb > 0 moves member
    i's fluid particles by perturb x d_p x N(0, 1) (seed i) first, so that identical members
    become independent realisations of the same flow (an ensemble). Periodic channels are
    `columns` particle columns long where given, else length_factor x H."""
    from jaxsph import diagnostics, status
    from jaxsph.batch import stack
    from jaxsph.diagnostics import ProfileObserver
    from jaxsph.runner import initial_velocity
    from jaxsph.scenes import channel, periodic_length
    from jaxsph.simulate import simulate

    hmax = max(s.depth for s in specs)
    scenes = []
    for s in specs:
        vel = initial_velocity(s, "column", dp=dp, sphere_diameter=0.024,
                               turbulence="mixing-length")
        if level == "2d-inflow-outflow":
            from jaxsph.boundaries import open_channel

            if len(specs) > 1:
                raise ValueError("2d-inflow-outflow runs one test per process")
            scenes.append(open_channel(depth=s.depth, slope=s.slope, rd=s.rd, dp=dp,
                                       sphere_diameter=0.024, velocity=vel, cfl=cfl,
                                       integrator=integrator, scheme=sph_scheme))
        else:
            scenes.append(channel(depth=s.depth, slope=s.slope, rd=s.rd, dp=dp,
                                  length=periodic_length(s.depth, dp, columns=columns,
                                                         length_over_h=length_factor),
                                  length_max=periodic_length(hmax, dp, columns=columns,
                                                             length_over_h=length_factor),
                                  depth_max=hmax, velocity=vel, cfl=cfl,
                                  integrator=integrator, scheme=sph_scheme))
    if perturb > 0:
        import dataclasses

        from jaxsph.state import FLUID

        for i, sc in enumerate(scenes):
            fluid = np.asarray(sc.tags.kind == FLUID) & np.asarray(sc.tags.active)
            noise = np.random.default_rng(i).normal(size=np.shape(sc.state.pos))
            pos = np.asarray(sc.state.pos) + perturb * dp * noise * fluid[:, None]
            scenes[i] = dataclasses.replace(sc, state=sc.state._replace(
                pos=np.asarray(pos, np.asarray(sc.state.pos).dtype)))
    batch = scenes[0] if len(scenes) == 1 else stack(scenes)
    obs = ProfileObserver(n_bins=int(round(1.05 * hmax / dp)), window=window)
    log = {"t": [], "u": []}

    def on_chunk(info):
        log["t"].append(np.atleast_1d(info["time"]).copy())
        log["u"].append(np.atleast_1d(np.asarray(diagnostics.depth_mean_velocity(
            info["carry"].state, info["carry"].tags))))

    t0 = time.perf_counter()
    res = simulate(batch, duration=duration, observer=obs, callback=on_chunk, blocks_per_chunk=8)
    wall = time.perf_counter() - t0
    prof = diagnostics.profiles(res.accum, batch.params, obs)
    t_all, u_all = np.asarray(log["t"]), np.asarray(log["u"])
    steps = np.atleast_1d(np.asarray(res.steps))
    flags = np.atleast_1d(np.asarray(res.flags))
    n_active = np.atleast_1d(np.asarray(np.sum(batch.tags.active, -1)))
    rows = []
    for i, s in enumerate(specs):
        u, z, cnt = np.atleast_2d(prof["u"])[i], np.atleast_2d(prof["z"])[i], \
            np.atleast_2d(prof["count"])[i]
        sel = np.isfinite(u) & (cnt > 0) & (z <= s.depth)
        # U is the mean velocity of all fluid particles, Q / H, over the last window (the
        # profile's bins stop at H and would leave out the fastest particles above it); in the
        # crest datum less the flow below the crests, over H (`jaxsph.datum.bulk_velocity`,
        # what the measured U is: equal to the mean in the bed datum)
        ubar = window_mean(t_all[:, i], u_all[:, i], window)
        full = np.isfinite(u) & (cnt > 0)
        ubar, factor = _over_datum(s, ubar, z[full], u[full])
        mae, mae_rel = _accuracy(s, z[sel], u[sel])
        steady, _, _ = diagnostics.steady_state(t_all[:, i], u_all[:, i], window)
        prof_i = {k: np.atleast_2d(prof[k])[i][sel].tolist()
                  for k in ("z", "u", "dudz", "tau_xz", "nu_t", "reynolds_xz")}
        rows.append({"U_model": ubar, "mae": mae, "mae_rel": mae_rel, "steady": bool(steady),
                     "profile": prof_i,
                     "status": status.describe(int(flags[i])), "particles": int(n_active[i]),
                     "particle_steps": int(steps[i]) * int(n_active[i]),
                     "wall_s": wall / len(specs), "sim_time": duration,
                     "series": [t_all[:, i].tolist(), (factor * u_all[:, i]).tolist()]})
    return rows


def _over_datum(spec, mean_u, z, u):
    """(U over H above the spec's datum, its ratio to the fluid's mean velocity mean_u). The
    rows' U(t) series are stored times this ratio, so that `report`, which takes U from the
    series, finds the same U (a constant factor leaves the steady test unchanged)."""
    from jaxsph.datum import bulk_velocity

    ub = float(bulk_velocity(mean_u, z=np.asarray(z, float), u=np.asarray(u, float),
                             depth=spec.depth, rd=spec.rd, datum=spec.reference))
    return ub, ub / mean_u


def _run_calibration_runs(specs, dp, duration, window, columns):
    """The 2D runs as the 2D calibration makes them (`calibration.ensemble.run_ensemble`, its
    default settings with one member: buckets, c_0 = max(6 m/s, 10 u_max) per bucket with the
    bed-normal gravity scaled to keep c_0 = 16 m/s's compression, the column start, U corrected
    to its fitted asymptote), so that the chart shows what the calibration's settings buy. U is
    the same quantity as `_run_2d`'s: over H above the datum, the mean over the last window
    (here corrected to the fitted asymptote: `EnsembleResult.bulk`)."""
    import dataclasses

    from calibration.ensemble import DEFAULT_SETTINGS, run_ensemble
    from jaxsph import status

    s = dataclasses.replace(DEFAULT_SETTINGS, dp=dp, duration=duration, window=window,
                            members=1, columns=columns or DEFAULT_SETTINGS.columns)
    t0 = time.perf_counter()
    res = run_ensemble(specs, s, log=None)
    wall = time.perf_counter() - t0
    rows = []
    for i, spec in enumerate(specs):
        t, u = np.asarray(res.series[i]["t"], float), np.asarray(res.series[i]["u"])[:, 0]
        # U over H above the datum, corrected to its asymptote: the calibration's own U
        ubar = float(res.bulk[i, 0])
        factor = ubar / window_mean(t, u, window)  # (the series stored in that U, `_over_datum`)
        prof = res.profile(i)
        mae, mae_rel = _accuracy(spec, prof["z"], prof["u"])
        rows.append({"U_model": ubar, "mae": mae, "mae_rel": mae_rel,
                     "steady": bool(res.ok[i, 0]), "status": status.describe(int(res.flags[i, 0])),
                     "particles": int(res.particles[i]),
                     "particle_steps": int(res.steps[i, 0]) * int(res.particles[i]),
                     "wall_s": wall / len(specs), "sim_time": duration,
                     "asymptote": float(res.asymptote[i, 0]),
                     "asymptote_err": float(res.asymptote_err[i, 0]),
                     "sound_speed": float(res.sound_speed[i]),
                     "profile": {"z": prof["z"].tolist(), "u": prof["u"].tolist(),
                                 "dudz": prof["dudz"].tolist(), "tau_xz": prof["tau"].tolist()},
                     "series": [t.tolist(), (factor * u).tolist()]})
    return rows


def window_mean(t, u, window) -> float:
    """Mean of a run's depth-mean velocity series over its last `window` seconds."""
    t, u = np.asarray(t, float), np.asarray(u, float)
    return float(np.mean(u[t > t[-1] - window]))


def child(args) -> None:
    """One configuration: prints one JSON line per test."""
    import jax

    from jaxsph.cases import calibrated_rd
    from jaxsph.runner import ChannelSpec

    specs = [ChannelSpec.from_case(t, rd=calibrated_rd(t)) for t in args.tests]
    level, dp = args.levels[0], args.dps[0]
    cpu0 = _cpu_s()
    if level in ("continuum", "lattice"):
        rows = _run_columns(level, specs, dp, args.scheme)
    elif args.calibration_runs:
        if level != "2d-periodic" or args.scheme != "consistent":
            raise SystemExit("--calibration-runs: the calibration's runs are 2d-periodic, with"
                             " the consistent scheme")
        rows = _run_calibration_runs(specs, dp, args.time, args.window, args.columns)
    else:
        rows = _run_2d(level, specs, dp, args.time, args.window, args.length, args.integrator,
                       args.cfl, sph_scheme=args.scheme, columns=args.columns)
    cpu = (_cpu_s() - cpu0) / len(specs)
    dudr = _column_sensitivity(specs, dp)
    rss = _peak_rss_mb()
    for s, r, g in zip(specs, rows, dudr, strict=True):
        rd_cal = s.rd + (s.bulk_velocity - r["U_model"]) / g
        r.update({"test_id": s.test_id, "level": level, "dp": dp,
                  "length_over_h": (args.length if level == "2d-periodic" and not args.columns
                                    else ""),
                  "columns": args.columns if level == "2d-periodic" and args.columns else "",
                  "sph_scheme": args.scheme if level != "continuum" else "",
                  "scheme": scheme_name(args) if level.startswith("2d") else "",
                  "peak_rss_mb": rss, "cpu_s": cpu, "rd": s.rd, "U_data": s.bulk_velocity,
                  "U_rel_error": (r["U_model"] - s.bulk_velocity) / s.bulk_velocity,
                  "dudrd": float(g), "rd_cal": float(rd_cal),
                  "backend": jax.default_backend()})
        print("ROW " + json.dumps(r), flush=True)


def scheme_name(args) -> str:
    """'' for the spec's scheme (predictor-corrector, C = 0.25), else e.g. 'leapfrog C=1'; the
    calibration's runs (`--calibration-runs`) are named for their settings."""
    if getattr(args, "calibration_runs", False):
        return "calibration runs (c0 rule, asymptote)"
    if args.integrator == "predictor-corrector" and args.cfl == 0.25:
        return ""
    return f"{args.integrator} C={args.cfl:g}"


def _all_tests():
    from jaxsph.cases import flume_cases

    return [c.test_id for c in flume_cases()]


def measure(args) -> None:
    out_csv = os.path.join(args.out, "speed_accuracy.csv")
    series_json = os.path.join(args.out, "speed_accuracy_series.json")
    rows = []
    if args.append and os.path.exists(out_csv):
        with open(out_csv) as f:
            rows = list(csv.DictReader(f))
    series = {}
    if args.append and os.path.exists(series_json):
        with open(series_json) as f:
            series = json.load(f)
    from jaxsph.cases import get_case
    from jaxsph.scenes import MIN_ROWS

    for level in args.levels:
        for dp in args.dps:
            fine = [t for t in args.tests if round(get_case(t).depth / dp) >= MIN_ROWS]
            for t in sorted(set(args.tests) - set(fine)):
                print(f"  {t}: skipped at d_p = {dp} m (fewer than {MIN_ROWS} rows over H)")
            if not fine:
                continue
            groups = [[t] for t in fine] if level == "2d-inflow-outflow" else [fine]
            for tests in groups:
                cmd = [sys.executable, __file__, "--child", "--levels", level, "--dps", str(dp),
                       "--tests", ",".join(tests), "--time", str(args.time), "--window",
                       str(args.window), "--length", str(args.length), "--integrator",
                       args.integrator, "--cfl", str(args.cfl), "--scheme", args.scheme]
                if args.columns:
                    cmd += ["--columns", str(args.columns)]
                if args.calibration_runs:
                    cmd += ["--calibration-runs"]
                print(f"[{datetime.datetime.now():%H:%M:%S}] {level} d_p = {dp} m,"
                      f" {len(tests)} test(s)", flush=True)
                proc = subprocess.run(cmd, capture_output=True, text=True)
                got = [json.loads(line[4:]) for line in proc.stdout.splitlines()
                       if line.startswith("ROW ")]
                if proc.returncode != 0 or not got:
                    tail = proc.stderr.strip().splitlines()[-3:]
                    print(f"  failed (rc {proc.returncode}): {' | '.join(tail)}", flush=True)
                    for t in tests:
                        rows.append({"test_id": t, "level": level, "dp": dp,
                                     "length_over_h": "" if args.columns else args.length,
                                     "columns": args.columns or "", "status":
                                     "failed: " + " | ".join(tail)})
                    continue
                for r in got:
                    key = f"{r['test_id']}|{level}|{dp}|{_length_label(r)}"
                    key += f"|{r['scheme']}" if r.get("scheme") else ""
                    if "series" in r:
                        series[key] = r.pop("series")
                    if "profile" in r:  # the last window's profiles (u, du/dz, tau_xz, nu_t)
                        series[key + "|profile"] = r.pop("profile")
                    print(f"  {r['test_id']}: U = {r['U_model']:.4f} (data {r['U_data']:.4f},"
                          f" {100 * r['U_rel_error']:+.1f} %), MAE/U {100 * r['mae_rel']:.1f} %,"
                          f" steady {r['steady']}, {r['wall_s']:.1f} s, {r['status']}",
                          flush=True)
                    rows = [q for q in rows if _config_key(q) != _config_key(r)]  # a rerun
                    rows.append({k: r.get(k, "") for k in FIELDS})  # supersedes its old row
                _write(out_csv, rows)
                with open(series_json, "w") as f:
                    json.dump(series, f)


def _length_label(r) -> str:
    """A 2D row's channel length as its keys spell it: L / H, or 'c<columns>' (L = columns d_p)."""
    if r.get("columns"):
        return f"c{int(float(r['columns']))}"
    return str(r.get("length_over_h") or "")


def _config_key(r):
    """What identifies a measured configuration of one test (the simulated time does not)."""
    lh = r.get("length_over_h") or ""
    return (r["test_id"], r["level"], float(r["dp"]), float(lh) if lh != "" else "",
            _length_label(r) if r.get("columns") else "", r.get("sph_scheme") or "",
            r.get("scheme") or "")


def _write(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _num(r, k):
    try:
        return float(r[k])
    except (KeyError, TypeError, ValueError):
        return float("nan")


def _series_key(series, r):
    """The key of a row's U(t) series in the series file (None if it has none)."""
    tail = f"|{r['scheme']}" if r.get("scheme") else ""
    for dp in (r["dp"], float(r["dp"])):  # keys were written with the child's float formatting
        key = f"{r['test_id']}|{r['level']}|{dp}|{_length_label(r)}" + tail
        if key in series:
            return key
    return None


def _series(series, r):
    key = _series_key(series, r)
    return series[key] if key else None


def is_steady(r) -> bool:
    return str(r.get("steady")) == "True"


def reference_2d(rows):
    """The reference of each test: its finest 2D run that passed the 2 % steady test at its end
    (the longer run where two share a d_p). Transient 2D runs are never a reference."""
    finest = {}
    for r in rows:
        if not (r["level"].startswith("2d") and is_steady(r) and np.isfinite(_num(r, "U_model"))):
            continue
        t = r["test_id"]
        key = (_num(r, "dp"), -_num(r, "sim_time"))
        if t not in finest or key < (_num(finest[t], "dp"), -_num(finest[t], "sim_time")):
            finest[t] = r
    return finest


def summarise(rows):
    """One row per (level, d_p, L/H or columns, 2D scheme, time stepping): mean cost and errors
    over its tests, and each test's U and R_cal differences from the finest steady 2D result
    of that test (`reference_2d`), over the tests where the row itself is steady (`vs_tests`
    of them; a transient run's U is a snapshot, not the level's answer). Every U is the row's own: a
    column's steady value, a 2D run's mean over its last window."""
    ok = [r for r in rows if r.get("status") == "ok"]
    finest = reference_2d(ok)
    groups = {}
    for r in ok:
        groups.setdefault((r["level"], _num(r, "dp"), r["length_over_h"], r.get("columns") or "",
                           r.get("sph_scheme") or "", r.get("scheme") or ""), []).append(r)
    out = []
    for (level, dp, lh, cols, sph, scheme), rs in sorted(
            groups.items(), key=lambda kv: (LEVELS.index(kv[0][0]), -kv[0][1], kv[0][5])):
        # the error of a level is that of its steady answers: transient rows are left out
        ref = [(r, finest[r["test_id"]]) for r in rs if r["test_id"] in finest and is_steady(r)]
        d_u = [abs(_num(r, "U_model") - _num(f, "U_model")) / _num(f, "U_model") for r, f in ref]
        d_rd = [abs(_num(r, "rd_cal") - _num(f, "rd_cal")) for r, f in ref]
        out.append({
            "level": level, "dp": dp, "length_over_h": lh,
            "columns": int(float(cols)) if cols else "", "sph_scheme": sph, "scheme": scheme,
            "tests": len(rs),
            "sim_time": float(np.max([_num(r, "sim_time") for r in rs])),
            "wall_s_per_test": float(np.mean([_num(r, "wall_s") for r in rs])),
            "cpu_s_per_test": float(np.mean([_num(r, "cpu_s") for r in rs])),
            "particle_steps_per_test": float(np.mean([_num(r, "particle_steps") for r in rs])),
            "peak_rss_mb": float(np.max([_num(r, "peak_rss_mb") for r in rs])),
            "U_err_vs_data_mean": float(np.mean([abs(_num(r, "U_rel_error")) for r in rs])),
            "mae_rel_mean": float(np.mean([_num(r, "mae_rel") for r in rs])),
            "U_diff_vs_finest_2d_max": float(np.max(d_u)) if d_u else float("nan"),
            "rd_cal_diff_vs_finest_2d_mm": 1e3 * float(np.max(d_rd)) if d_rd else float("nan"),
            "vs_tests": len(d_u),
            "steady_fraction": float(np.mean([is_steady(r) for r in rs])),
        })
    return out, finest


def stress_shares(test_id, prof, lo=0.2, hi=0.8, dp=None, sph_scheme="k17"):
    """Mid-depth (lo < z/H < hi) means of the SPS stress and of the resolved Reynolds stress as
    fractions of the linear total stress g S0 (z_s - z) that a steady uniform flow must carry
    (z_s = H for k17; for the consistent scheme its mirror plane H + dz/2,
    `ghosts.surface_elevation`, so that the water the particles hold is weighed), and the
    mid-depth eddy viscosity [m^2/s]. NaN where the profile lacks a quantity."""
    from jaxsph.cases import get_case
    from jaxsph.diagnostics import linear_stress
    from jaxsph.ghosts import surface_elevation

    case = get_case(test_id)
    z_s = (float(surface_elevation(case.depth, dp)) if sph_scheme == "consistent"
           else case.depth)
    z = np.asarray(prof["z"], float)
    sel = (z > lo * case.depth) & (z < hi * case.depth)
    total = linear_stress(z[sel], depth=z_s, slope=case.slope)

    def share(key):
        if key not in prof:
            return float("nan")
        return float(np.mean(np.asarray(prof[key], float)[sel] / total))

    return {"sps_share": share("tau_xz"), "reynolds_share": share("reynolds_xz"),
            "nu_t_mid": (float(np.mean(np.asarray(prof["nu_t"], float)[sel])) if "nu_t" in prof
                         else float("nan"))}


def resolution_table(rows, series):
    """The 2D periodic runs of each test by d_p: U, its error against the measured U, the
    linearised calibrated R_d, whether it was steady, and the mid-depth stress shares."""
    out = []
    for r in rows:
        if r.get("status") != "ok" or r["level"] != "2d-periodic":
            continue
        key = _series_key(series, r)
        row = {"test_id": r["test_id"], "dp": _num(r, "dp"), "length_over_h": r["length_over_h"],
               "scheme": r.get("scheme") or "spec", "sim_time": _num(r, "sim_time"),
               "steady": is_steady(r), "U": _num(r, "U_model"),
               "U_rel_error": _num(r, "U_rel_error"), "rd": _num(r, "rd"),
               "rd_cal": _num(r, "rd_cal")}
        prof = series.get(key + "|profile") if key else None
        row.update(stress_shares(r["test_id"], prof, dp=_num(r, "dp"),
                                 sph_scheme=r.get("sph_scheme") or "k17") if prof else
                   {"sps_share": float("nan"), "reynolds_share": float("nan"),
                    "nu_t_mid": float("nan")})
        out.append(row)
    return sorted(out, key=lambda q: (q["test_id"], q["scheme"], -q["dp"]))


def pareto(points):
    """Indices of the points not dominated in (cost, error), both smaller-is-better."""
    idx = []
    for i, (c, e) in enumerate(points):
        if not any((c2 <= c and e2 <= e) and (c2 < c or e2 < e) for c2, e2 in points):
            idx.append(i)
    return sorted(idx, key=lambda i: points[i][0])


def reference_spread(out, spread_from=None):
    """The relative realisation spread of the 2D reference and where it comes from; (0, '') if
    nothing measured it.

    Without `spread_from`: the standard deviation / mean of U of the ensembles of
    `rd_sweep_2d.py --members` under `out` (the largest if there are several). With it, a
    `consistency.py` results CSV: the largest |U_disordered - U_column start| / U_column start
    over its pairs of runs that differ only by the start (jitter 0 against jitter > 0)."""
    import glob

    best, where = 0.0, ""
    if spread_from is not None:
        with open(spread_from) as f:
            rows = [r for r in csv.DictReader(f) if r.get("status") == "ok"]

        def same(r):
            return tuple(r[k] for k in ("case", "scheme", "integrator", "cfl", "dp", "time",
                                        "variant"))

        starts = {same(r): r for r in rows if float(r["jitter"]) == 0}
        for r in rows:
            ref = starts.get(same(r))
            if float(r["jitter"]) > 0 and ref is not None:
                d = abs(_num(r, "U") / _num(ref, "U") - 1)
                if d > best:
                    best = d
                    where = (f"{os.path.basename(spread_from)}: {r['case']} at d_p ="
                             f" {1e3 * _num(r, 'dp'):g} mm, {_num(r, 'time'):g} s, from the"
                             f" column start and from a {r['jitter']} d_p disordered start (the"
                             f" largest of the pairs there)")
        return best, where
    for path in sorted(glob.glob(os.path.join(out, "rd_sweep_*_ensemble.csv"))):
        with open(path) as f:
            rows = list(csv.DictReader(f))
        groups = {}
        for r in rows:
            groups.setdefault(r["rd"], []).append(_num(r, "U_model"))
        for rd, us in groups.items():
            if len(us) > 1 and np.std(us, ddof=1) / np.mean(us) > best:
                best = float(np.std(us, ddof=1) / np.mean(us))
                where = (f"{os.path.basename(path)}: {len(us)} realisations of"
                         f" {rows[0]['test_id']} at d_p = {1e3 * _num(rows[0], 'dp'):g} mm,"
                         f" R_d = {1e3 * float(rd):g} mm")
    return best, where


FIGURE_GROUPS = {  # legend label: marker, colour, whether the d_p series is joined by a line
    "continuum column": dict(marker="o", color="C0", line=True),
    "lattice column": dict(marker="s", color="C1", line=True),
    "2D periodic, 40-80 s, leapfrog C = 1": dict(marker="^", color="C2", line=True),
    "2D periodic, 30 s, leapfrog C = 1, 10 columns": dict(marker="^", color="C2", line=True),
    "2D periodic, 6-10 s transients": dict(marker="D", color="0.45", line=False),
    "2D inflow/outflow, 6 s": dict(marker="v", color="C3", line=False),
}


def _figure_group(s) -> str:
    """The legend group of a summary row of the speed-accuracy figure."""
    if s["level"] in ("continuum", "lattice"):
        return f"{s['level']} column"
    if s["level"] == "2d-inflow-outflow":
        return "2D inflow/outflow, 6 s"
    if s["scheme"] == "leapfrog C=1" and float(s["sim_time"]) >= 40:
        return "2D periodic, 40-80 s, leapfrog C = 1"
    if s["scheme"] == "leapfrog C=1" and float(s["sim_time"]) >= 30 and s.get("columns"):
        return "2D periodic, 30 s, leapfrog C = 1, 10 columns"
    return "2D periodic, 6-10 s transients"


def report(args) -> None:
    with open(os.path.join(args.out, "speed_accuracy.csv")) as f:
        rows = list(csv.DictReader(f))
    series_path = os.path.join(args.out, "speed_accuracy_series.json")
    series = {}
    if os.path.exists(series_path):
        with open(series_path) as f:
            series = json.load(f)
    from jaxsph.diagnostics import steady_state

    for r in rows:  # one steady test and one U for all 2D runs, from their U(t) series
        s = _series(series, r) if r["level"].startswith("2d") else None
        if s is not None:
            r["steady"] = steady_state(s[0], s[1], args.window)[0]  # windows end at the end
            g = _num(r, "dudrd")
            if not np.isfinite(g):  # rows written before dU/dR_d was stored
                g = (_num(r, "U_data") - _num(r, "U_model")) / (_num(r, "rd_cal") - _num(r, "rd"))
            u = window_mean(s[0], s[1], args.window)  # Q / H over the last window
            r["U_model"], r["U_rel_error"] = u, (u - _num(r, "U_data")) / _num(r, "U_data")
            r["rd_cal"] = _num(r, "rd") + (_num(r, "U_data") - u) / g
    summary, finest = summarise(rows)
    path = os.path.join(args.out, "speed_accuracy_summary.csv")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    machine = (f"{platform.machine()} CPU, {os.cpu_count()} cores"
               if not args.machine else args.machine)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.8))
    metrics = (("U_diff_vs_finest_2d_max", "max over the tests of |U - U_ref| / U_ref",
                "(a) depth-mean velocity against the finest 2D run"),
               ("mae_rel_mean", "mean over the tests of MAE(u) / U",
                "(b) profile against the log-law reconstruction"))
    handles = {}
    for a, (key, label, title) in zip(ax, metrics, strict=True):
        groups = {}
        for s in summary:
            if np.all(np.isfinite([s["cpu_s_per_test"], s[key]])):
                groups.setdefault(_figure_group(s), []).append(s)
        for group, members in groups.items():
            style = FIGURE_GROUPS[group]
            members.sort(key=lambda s: s["dp"])
            x = [s["cpu_s_per_test"] for s in members]
            y = [s[key] for s in members]
            if style["line"] and len(members) > 1:
                a.plot(x, y, color=style["color"], lw=0.8, alpha=0.6)
            for s, xi, yi in zip(members, x, y, strict=True):
                steady = s["steady_fraction"] == 1.0
                h = a.scatter(xi, yi, marker=style["marker"], s=36, color=style["color"],
                              facecolors=style["color"] if steady else "none")
                handles.setdefault(group, h)
                a.annotate(f"{1e3 * s['dp']:g}", (xi, yi), fontsize=7, xytext=(4, 2),
                           textcoords="offset points", color=style["color"])
        a.set_xscale("log")
        a.set_xlabel("CPU seconds per test (compilation included)")
        a.set_ylabel(label)
        a.set_title(title, fontsize=10)
        a.grid(alpha=0.3)
    hollow = ax[0].scatter([], [], marker="o", color="grey", facecolors="none")
    fig.legend([handles[g] for g in FIGURE_GROUPS if g in handles] + [hollow],
               [g for g in FIGURE_GROUPS if g in handles]
               + ["hollow: not steady in every test"],
               loc="lower center", ncol=3, fontsize=8, frameon=False,
               title="numbers by the markers: d_p in mm", title_fontsize=8,
               bbox_to_anchor=(0.5, -0.12))
    by_kind = {}  # the finest 2D result of each test, grouped by what it is
    for t, r in sorted(finest.items()):
        scheme = f" ({r['scheme']})" if r.get("scheme") else ""
        by_kind.setdefault(f"2D d_p {1e3 * _num(r, 'dp'):g} mm{scheme}, steady at"
                           f" t = {_num(r, 'sim_time'):g} s", []).append(t)
    ref = "; ".join((ts[0] if len(ts) == 1 else f"{len(ts)} tests") + ": " + kind
                    for kind, ts in by_kind.items()) or "-"
    print(f"U_ref of panel (a), the finest steady 2D run of each test: {ref}")
    sph = sorted({r["sph_scheme"] or "k17" for r in rows if r["level"].startswith("2d")
                  and "sph_scheme" in r} or {"k17"})  # (rows before the option were k17's)
    fig.suptitle(f"Cost against accuracy of the model levels (2D: the {', '.join(sph)} scheme);"
                 f" {machine}",
                 fontsize=11)
    fig.savefig(os.path.join(args.out, "speed_accuracy.png"), dpi=120, bbox_inches="tight")
    convergence_figure(rows, series, args.out)
    steady_figure(rows, series, args.out, args.window)
    res = resolution_table(rows, series)
    if res:
        from common import write_rows  # benchmarks/common.py

        write_rows(os.path.join(args.out, "speed_accuracy_resolution.csv"), res)
        print("2D periodic runs by d_p (shares of g H S0 (1 - z/H) over 0.2 < z/H < 0.8):")
        for q in res:
            print(f"  {q['test_id']} {1e3 * q['dp']:g} mm {q['scheme']:>16} t={q['sim_time']:g} s"
                  f" steady={q['steady']!s:5} U={q['U']:.4f} ({100 * q['U_rel_error']:+.1f} %)"
                  f" R_cal={1e3 * q['rd_cal']:.1f} mm SPS {q['sps_share']:.2f}"
                  f" Reynolds {q['reynolds_share']:.2f}")
    print(f"wrote {path} and speed_accuracy.png")
    for s in summary:
        print(json.dumps(s))
    if args.fidelity_out:
        bounds = [{"level": s["level"], "dp": s["dp"], "length_over_h": s["length_over_h"],
                   "columns": s["columns"], "sph_scheme": s["sph_scheme"], "scheme": s["scheme"],
                   "cpu_s_per_test": s["cpu_s_per_test"],
                   "error_bound": s["U_diff_vs_finest_2d_max"], "tests": s["vs_tests"],
                   **({"sim_time": s["sim_time"], "window": args.window}
                      if s["level"].startswith("2d") else {})}
                  for s in summary if np.isfinite(s["U_diff_vs_finest_2d_max"])]
        spread, spread_from = reference_spread(args.out, args.spread_from)
        doc = {"source": "python benchmarks/speed_accuracy.py --report (this file is its output)",
               "measured": f"{datetime.date.today()}, {machine}",
               "error": "max over the measured tests of |U - U_2D,finest| / U_2D,finest,"
                        " U the depth-mean velocity (a 2D run's mean over its last window,"
                        " after it passed the 2 % steady test); reference: the finest steady"
                        " 2D run of each test: " + ref,
               "reference_spread": spread,
               "reference_spread_from": spread_from,
               "levels": bounds}
        with open(args.fidelity_out, "w") as f:
            json.dump(doc, f, indent=1)
        print(f"wrote {args.fidelity_out}")


def steady_figure(rows, series, out, window):
    """U(t) / U_measured of every long 2D periodic run (at least four windows), one panel per
    (d_p, scheme), each run's averaging window drawn thick: the evidence that the averaging
    window is steady (solid line: passed the 2 % test against the window before; dashed: did
    not)."""
    import matplotlib.pyplot as plt

    panels = {}
    for r in rows:
        s = _series(series, r)
        if (r["level"] == "2d-periodic" and r.get("status") == "ok" and s is not None
                and _num(r, "sim_time") >= 4 * window):
            panels.setdefault((-_num(r, "dp"), r.get("scheme") or "spec scheme"), []).append((r, s))
    if not panels:
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.2), squeeze=False)
    for ax, ((neg_dp, scheme), runs) in zip(axes[0], sorted(panels.items()), strict=True):
        for i, (r, (t, u)) in enumerate(sorted(runs, key=lambda q: q[0]["test_id"])):
            t, u = np.asarray(t), np.asarray(u) / _num(r, "U_data")
            colour = plt.get_cmap("tab20")(i % 20)
            ax.plot(t, u, color=colour, lw=0.8, ls="-" if is_steady(r) else "--",
                    label=r["test_id"])
            last = t > t[-1] - window  # the averaging window, thick
            ax.plot(t[last], u[last], color=colour, lw=2.5)
        ax.axhline(1.0, color="k", lw=0.8)
        n_ok = sum(is_steady(r) for r, _ in runs)
        ax.set_title(f"2D periodic, d_p = {-1e3 * neg_dp:g} mm, {scheme}: {n_ok} of {len(runs)}"
                     f" steady\n(2 %, {window:g} s windows; thick: the last)", fontsize=9)
        ax.set_xlabel("simulated time [s] (from the lattice column's steady state)")
        ax.set_ylabel("U / U measured")
        ax.legend(fontsize=6, ncol=2)
    fig.savefig(os.path.join(out, "speed_accuracy_steady.png"), dpi=120, bbox_inches="tight")


def convergence_figure(rows, series, out):
    """Depth-mean velocity against time of every 2D run, with the columns' steady values."""
    import matplotlib.pyplot as plt

    n2d = {}
    for r in rows:
        if r["level"].startswith("2d") and r.get("status") == "ok":
            n2d[r["test_id"]] = n2d.get(r["test_id"], 0) + 1
    tests = sorted(t for t, k in n2d.items() if k >= 3)  # the tests with a resolution study
    if not tests:
        return
    fig, axes = plt.subplots(1, len(tests), figsize=(6 * len(tests), 4), squeeze=False)
    for ax, tid in zip(axes[0], tests, strict=True):
        for r in rows:
            if r["test_id"] != tid or r.get("status") != "ok":
                continue
            s = _series(series, r)
            lab = f"{r['level']} {1e3 * _num(r, 'dp'):g} mm"
            if r["level"].startswith("2d") and s is not None:
                lh = f", L = {float(r['length_over_h']):g} H" if r["length_over_h"] else ""
                lh += f", {r['scheme']}" if r.get("scheme") else ""
                ax.plot(s[0], s[1], label=lab + lh, color=plt.get_cmap("tab20")(len(ax.lines) % 20))
            elif r["level"] == "lattice":
                ax.axhline(_num(r, "U_model"), ls=":", lw=1, color="grey")
        ax.axhline(_num(next(r for r in rows if r["test_id"] == tid), "U_data"), color="k",
                   ls="--", label="measured U")
        ax.set_title(f"{tid}: 2D from the lattice column start (dotted: lattice columns, all"
                     " d_p)", fontsize=9)
        ax.set_xlabel("simulated time [s]")
        ax.set_ylabel("depth-mean velocity [m/s]")
        ax.legend(fontsize=7)
    fig.savefig(os.path.join(out, "speed_accuracy_convergence.png"), dpi=120,
                bbox_inches="tight")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", default="continuum,lattice")
    ap.add_argument("--dps", default="0.005,0.004,0.003,0.002")
    ap.add_argument("--tests", default="all")
    ap.add_argument("--time", type=float, default=40.0, help="2D: simulated seconds")
    ap.add_argument("--window", type=float, default=5.0,
                    help="2D: averaging window and the steady test's window [s]")
    ap.add_argument("--length", type=float, default=4.0, help="2D periodic: L / H")
    ap.add_argument("--columns", type=int, default=None,
                    help="2D periodic: instead of --length, L = COLUMNS x d_p")
    ap.add_argument("--scheme", default="consistent", choices=["consistent", "k17"],
                    help="2D scheme (default consistent, the solver's default)")
    ap.add_argument("--spread-from", default=None, metavar="CSV",
                    help="--report: take the 2D reference's realisation spread from the"
                         " column-start and disordered-start pairs of this consistency.csv"
                         " (default: the rd_sweep_*_ensemble.csv under --out)")
    ap.add_argument("--integrator", default="predictor-corrector",
                    help="2D: predictor-corrector (the spec's) or leapfrog")
    ap.add_argument("--cfl", type=float, default=0.25, help="2D: Courant number")
    ap.add_argument("--calibration-runs", action="store_true",
                    help="2D periodic: run as the 2D calibration's stages do (its default"
                         " settings, one member; --integrator and --cfl are then its own)")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--append", action="store_true", help="add rows to the existing CSV")
    ap.add_argument("--report", action="store_true", help="chart and summarise the CSV")
    ap.add_argument("--machine", default=None, help="machine description for the chart")
    ap.add_argument("--fidelity-out", default="jaxsph/data/fidelity.json")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.levels = args.levels.split(",")
    args.dps = [float(v) for v in args.dps.split(",")]
    bad = [v for v in args.levels if v not in LEVELS]
    if bad:
        ap.error(f"unknown level(s) {bad}; choose from {', '.join(LEVELS)}")
    args.tests = _all_tests() if args.tests == "all" else args.tests.split(",")
    os.makedirs(args.out, exist_ok=True)
    if args.child:
        child(args)
    elif args.report:
        report(args)
    else:
        measure(args)


if __name__ == "__main__":
    main()
