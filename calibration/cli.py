"""`jaxsph calibrate`: fit R_d to the flume tests' reconstructions, or to a user's profile.

    jaxsph calibrate                                   # all twelve tests, lattice column, sweep
    jaxsph calibrate --tests S004H40,S002H80 --model continuum --method gradient
    jaxsph calibrate --profile piv.csv --depth 0.05 --slope 0.004 --sphere-diameter 0.024

Writes DIR/calibration.csv (one row per test or profile), DIR/fit.json (the power laws and the
validation tests' comparison), DIR/calibrated.json ({test_id: R_d in m}),
DIR/reference_<id>.csv (the reference profiles used; a reconstruction says so in its header),
the figures (PNG), and prints a table.
Exit codes: 0 success, 2 bad input (a message, no traceback).
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time

EXIT_OK, EXIT_BAD_INPUT = 0, 2
DEFAULT_MODEL = "lattice"
COLUMNS = ("test_id", "role", "R_d", "R_d/H", "U_model", "U_data", "mae_u", "mae_u_lower",
           "mae_u_middle", "mae_u_upper", "mae_dudz", "bulk_error", "model", "method", "loss",
           "seconds", "reference", "depth", "slope", "u_star", "converged", "note")
# The CPU default of the 2D level: a coarse, short objective (see calibration/sph.py).
SPH_DEFAULTS = dict(spinup=0.05, average=0.02, bucket=6)
SPH_DESCENT = dict(steps=12, learning_rate=0.4)  # each 2D iteration is a spin-up and a rollout


class BadInput(ValueError):
    """What the user asked for cannot be done; reported as a message with exit code 2."""


def _say(args, *msg):
    if not getattr(args, "quiet", False):
        print(*msg, flush=True)


def resolve_model(args, depth: float | None = None) -> tuple[str, list[str]]:
    """The model level and any notes about how it was chosen (depth: the shallowest profile's,
    which `--fidelity auto` needs to keep enough particle rows)."""
    notes = []
    model = getattr(args, "model", None)
    if getattr(args, "fidelity", None) == "auto":
        from jaxsph import fidelity

        if model is not None:
            raise BadInput(f"give either --model {model} or --fidelity auto, not both")
        try:
            choice = fidelity.choose(args.tolerance, dp=args.dp, depth=depth,
                                     command="calibrate")
        except fidelity.FidelityError as e:
            raise BadInput(str(e)) from None
        notes.append(fidelity.describe(choice))
        model, args.dp = fidelity.CALIBRATE_NAMES[choice.level], choice.dp
    model = model or DEFAULT_MODEL
    if model == "column":
        model = "continuum"
    if model not in ("continuum", "lattice", "sph"):
        raise BadInput(f"unknown --model {model!r}; expected column, continuum, lattice or sph")
    return model, notes


def build_profiles(args):
    """The reference profiles: a user's file, or reconstructions of the chosen flume tests."""
    from calibration import data
    from jaxsph import cases

    ds = args.sphere_diameter
    if ds is None or not ds > 0:
        raise BadInput(f"--sphere-diameter {ds} must be a positive length in m (e.g. 0.024)")
    if args.profile is not None:
        if args.tests:
            raise BadInput("give either --profile FILE or --tests ID,..., not both")
        if args.depth is None or args.slope is None:
            raise BadInput("--profile needs the flow's --depth H (m, from the zero-velocity plane)"
                           " and --slope S0, e.g. --depth 0.05 --slope 0.004")
        try:
            return [data.load_profile(args.profile, depth=args.depth, slope=args.slope,
                                      sphere_diameter=ds, datum_offset=args.datum_offset)]
        except data.ProfileError as e:
            raise BadInput(str(e)) from None
    if args.depth is not None or args.slope is not None:
        raise BadInput("--depth and --slope describe a --profile FILE; without one, choose flume"
                       " tests with --tests (e.g. --tests S004H40)")
    if args.datum_offset:
        raise BadInput("--datum-offset shifts the z of a --profile FILE; the flume tests'"
                       " reconstructions are already on the zero-velocity plane")
    ids = None
    if args.tests:
        ids = [t.strip() for t in args.tests.split(",") if t.strip()]
        if not ids:
            raise BadInput("--tests is empty; give ids such as S004H40,S002H80")
        try:
            ids = [cases.get_case(t).test_id for t in ids]
        except ValueError as e:
            raise BadInput(str(e)) from None
        if len(set(ids)) != len(ids):
            raise BadInput(f"--tests names a test twice: {args.tests}")
    return data.reconstructions(ids, sphere_diameter=ds)


def build_model(level: str, args, profiles):
    from calibration.models import ColumnModel
    from calibration.sph import SphModel
    from jaxsph.columns import ColumnConfig

    dp = args.dp if args.dp is not None else (0.004 if level == "sph" else 0.002)
    if not dp > 0:
        raise BadInput(f"--dp {dp} must be a positive spacing in m (e.g. 0.002)")
    if level == "sph":
        model = SphModel(dp=dp, turbulence=args.turbulence, **SPH_DEFAULTS)
    else:
        depth_max = max([0.1] + [p.depth for p in profiles])
        model = ColumnModel(ColumnConfig(model=level, dp=dp, turbulence=args.turbulence,
                                         max_depth=depth_max))
    try:
        model.check(profiles)
    except ValueError as e:
        raise BadInput(str(e)) from None
    return model


def write_csv(results, path):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in results:
            w.writerow(r.row())
    return path


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and x != x:
        return None
    return x


def table(results) -> str:
    """The printed table (a reconstruction is marked as such)."""
    head = (f"{'test':>10} {'role':>4} {'H [m]':>6} {'S0':>6} {'R_d [mm]':>8} {'R_d/H':>7}"
            f" {'U_model':>7} {'U_data':>7} {'MAE_u':>7} {'low':>7} {'mid':>7} {'up':>7}"
            f" {'MAE_dudz':>8} {'s':>6}  reference")
    lines = [head]
    for r in results:
        m, p = r.metrics, r.profile
        ref = "RECONSTRUCTION (log law from U)" if p.reconstructed else f"measured {p.reference}"
        lines.append(
            f"{p.test_id:>10} {p.role:>4} {p.depth:6.3f} {p.slope:6.4f} {1e3 * r.rd:8.3f}"
            f" {r.rd_over_h:7.4f} {m['U_model']:7.4f} {m['U_data']:7.4f} {m['mae_u']:7.4f}"
            f" {m['mae_u_lower']:7.4f} {m['mae_u_middle']:7.4f} {m['mae_u_upper']:7.4f}"
            f" {m['mae_dudz']:8.3f} {r.seconds:6.2f}  {ref}" + ("" if r.ok else "  NOT CONVERGED"))
    return "\n".join(lines)


def calibrate_main(args) -> int:
    """Runs `jaxsph calibrate` from parsed arguments (see jaxsph/cli.py); returns the exit code."""
    try:
        return _calibrate(args)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _calibrate(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # columns in float64; 2D runs pick their dtype
    from calibration import analysis, data, fit, plots

    profiles = build_profiles(args)
    level, notes = resolve_model(args, depth=min(p.depth for p in profiles))
    model = build_model(level, args, profiles)
    out = args.out or "calibration_out"
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise BadInput(f"cannot create the output folder {out!r}: {e}") from None
    for n in notes:
        _say(args, n)
    recon = [p.test_id for p in profiles if p.reconstructed]
    if recon:
        _say(args, f"reference profiles of {len(recon)} test(s): log-law RECONSTRUCTIONS from the"
                   " measured bulk velocity U (Eq. 21, kappa = 0.41, B_r = 8.5), NOT"
                   " measurements")
    _say(args, f"calibrating {len(profiles)} profile(s): model {level}, method {args.method},"
               f" loss {args.loss}, d_p = {getattr(model, 'dp', None) or model.cfg.dp} m")
    t0 = time.perf_counter()
    kw = {}
    if level == "sph":
        kw = {} if args.method == "sweep" else dict(SPH_DESCENT)
    results = fit.calibrate(model, profiles, method=args.method, loss=args.loss, **kw)
    wall = time.perf_counter() - t0
    for p in profiles:
        data.write_profile_csv(p, os.path.join(out, f"reference_{p.test_id}.csv"))
    write_csv(results, os.path.join(out, "calibration.csv"))
    study = analysis.fit_study(results)
    study["settings"] = {"model": level, "method": args.method, "loss": args.loss,
                         "dp": getattr(model, "dp", None) or model.cfg.dp,
                         "turbulence": args.turbulence, "sphere_diameter": args.sphere_diameter,
                         "wall_seconds": wall,
                         "references": sorted({p.reference for p in profiles})}
    with open(os.path.join(out, "fit.json"), "w") as f:
        json.dump(_json_safe(study), f, indent=2)
    with open(os.path.join(out, "calibrated.json"), "w") as f:  # {test_id: R_d [m]}
        json.dump({r.profile.test_id: r.rd for r in results}, f, indent=2)
    figs = plots.study_figures(results, study, out)
    _say(args, table(results))
    for r in results:
        if "fell back" in r.note or not r.ok or r.model == "sph":
            _say(args, f"{r.profile.test_id}: {r.note}")
    law = study.get("depth_law")
    if law:
        _say(args, f"R_d/H = {law['a']:.4g} H^{law['b']:.4f}  (C tests, n = {law['n']},"
                   f" log-log R^2 = {law['r2']:.3f})")
        for v in study["validation"]:
            _say(args, f"  {v['test_id']:>9} (V): R_d/H = {v['R_d/H']:.4f}, curve"
                       f" {v['predicted_R_d/H']:.4f} ({100 * v['relative_error']:+.1f} %)")
    elif "depth_law_note" in study:
        _say(args, f"R_d/H = a H^b {study['depth_law_note']}")
    _say(args, f"wrote {os.path.join(out, 'calibration.csv')}, {os.path.join(out, 'fit.json')},"
               f" {len(figs)} figures  ({wall:.1f} s)")
    return EXIT_OK
