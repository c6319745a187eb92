"""`jaxsph calibrate`: fit R_d to the flume tests' reconstructions, or to a user's profile.

    jaxsph calibrate                                   # all twelve tests, lattice column, sweep
    jaxsph calibrate --tests S004H40,S002H80 --model continuum --method gradient
    jaxsph calibrate --profile piv.csv --depth 0.05 --slope 0.004 --sphere-diameter 0.024
    jaxsph calibrate --model sph --dp 0.004            # the 2D particle solver (minutes)
    jaxsph calibrate --model sph --method gradient     # ... by Newton on its own dU/dR_d
    jaxsph calibrate --model sph --resume calibration_out   # continue an interrupted one

Writes DIR/calibration.csv (one row per test or profile), DIR/fit.json (the power laws and the
validation tests' comparison), DIR/calibrated.json ({test_id: R_d in m}),
DIR/reference_<id>.csv (the reference profiles used; a reconstruction says so in its header),
the figures (PNG), and prints a table. With --model sph (calibration/cli_2d.py) the CSV
adds R_d_lo, R_d_hi (the ensemble's interval), R_d_run, U_spread, members, sim_time and stages;
DIR/profiles_2d.csv holds the 2D row profiles (z above the datum, z_bed above the zero-velocity
plane, u, du/dz, shear stress), DIR/column_vs_2d.png the
column's R_d beside the 2D R_d, and DIR/2d/ the checkpoints of the 2D stages. With --method
gradient the CSV also has dU_dRd (the 2D runs' forward-mode derivative, `jaxsph.tangents`) and
the data's interval R_d_data_lo .. R_d_data_hi (+- 2 sigma from the Jacobian; data_sigma and
data_sigma_is say which noise: a reconstruction's own error is unknown, so a stated 1 % of U).
Exit codes: 0 success, 2 bad input (a message, no traceback).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from calibration.outputs import meaning, table, write_outputs, write_resolution

EXIT_OK, EXIT_BAD_INPUT = 0, 2
DEFAULT_MODEL = "lattice"
LATTICE_SCHEME = "consistent"  # the lattice level's scheme: the default 2D scheme's reduction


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
    datum = parse_datum(args)
    if args.profile is not None:
        if args.tests:
            raise BadInput("give either --profile FILE or --tests ID,..., not both")
        if args.depth is None or args.slope is None:
            raise BadInput("--profile needs the flow's --depth H (m, above the datum: "
                           f"{datum.describe()}) and --slope S0, e.g. --depth 0.05 --slope 0.004")
        try:
            return [data.load_profile(args.profile, depth=args.depth, slope=args.slope,
                                      sphere_diameter=ds, datum=datum)]
        except data.ProfileError as e:
            raise BadInput(str(e)) from None
    if args.depth is not None or args.slope is not None:
        raise BadInput("--depth and --slope describe a --profile FILE; without one, choose flume"
                       " tests with --tests (e.g. --tests S004H40)")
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
    try:
        return data.reconstructions(ids, sphere_diameter=ds, datum=datum)
    except data.ProfileError as e:
        raise BadInput(str(e)) from None


def parse_datum(args):
    """The `jaxsph.datum.Datum` of --datum and --datum-offset (BadInput for a bad one)."""
    from jaxsph.datum import Datum

    try:
        datum = Datum(getattr(args, "datum", None) or "crest", args.datum_offset)
        datum.check(args.sphere_diameter)
    except ValueError as e:
        raise BadInput(str(e)) from None
    return datum


def build_model(level: str, args, profiles):
    """The column model of a column level (the 2D level is `_calibrate_2d`)."""
    from calibration.models import ColumnModel, column_depth
    from jaxsph.columns import ColumnConfig

    dp = args.dp if args.dp is not None else 0.002
    if not dp > 0:
        raise BadInput(f"--dp {dp} must be a positive spacing in m (e.g. 0.002)")
    # the lattice level is the default 2D scheme's 1D reduction (its sums, wall and drag strips)
    model = ColumnModel(ColumnConfig(model=level, dp=dp, turbulence=args.turbulence,
                                     max_depth=column_depth(profiles),
                                     **({"scheme": LATTICE_SCHEME} if level == "lattice" else {})))
    try:
        model.check(profiles)
    except ValueError as e:
        raise BadInput(str(e)) from None
    return model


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
    from calibration import analysis, fit

    profiles = build_profiles(args)
    level, notes = resolve_model(args, depth=min(p.depth for p in profiles))
    from calibration import losses

    args.loss = args.loss or losses.default_loss(profiles)
    notes.append(f"{profiles[0].datum.describe()}; loss {args.loss}: fits"
                 f" {losses.describe_loss(args.loss, profiles[0].reconstructed)}")
    method = getattr(args, "method", None) or ("multifidelity" if level == "sph" else "sweep")
    args.method = method
    if getattr(args, "law", None):
        from calibration import law_cli

        for n in notes:
            _say(args, n)
        return law_cli.run_laws(args, profiles, build_model, lambda *m: _say(args, *m), BadInput)
    if level == "sph":
        from calibration.cli_2d import calibrate_2d

        return calibrate_2d(args, profiles, notes)
    if method == "multifidelity":
        raise BadInput("--method multifidelity corrects the lattice column with 2D particle runs;"
                       " use it with --model sph (the column levels take sweep or gradient)")
    if getattr(args, "resume", None):
        raise BadInput("--resume continues a 2D calibration (--model sph); the column levels"
                       " finish in seconds, so just run them again")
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
               f" loss {args.loss}, d_p = {model.cfg.dp} m")
    t0 = time.perf_counter()
    results = fit.calibrate(model, profiles, method=args.method, loss=args.loss)
    res = None
    if args.resolution:
        from calibration.models import ColumnModel, column_depth

        # the answer is one of the ladder's points: the lattice's at its d_p, or the continuum's
        # (whose strip height the ladder takes as 2 mm)
        answer = [r.rd for r in results]
        res = resolution_ladder(
            args, profiles, dp=model.cfg.dp, scheme=LATTICE_SCHEME, near_bed={},
            known={model.cfg.dp: answer} if level == "lattice" else None,
            continuum=answer if level == "continuum" and model.cfg.dp == 0.002 else None)
        annotate(args, profiles, results, res, dp=model.cfg.dp, scheme=LATTICE_SCHEME,
                 near_bed={}, other=lambda ps: fit.calibrate(
                     ColumnModel(dataclasses.replace(model.cfg, max_depth=column_depth(ps))),
                     ps, method=args.method, loss=args.loss), carry=level == "lattice")
    wall = time.perf_counter() - t0
    study = analysis.fit_study(results)
    study["settings"] = {"model": level, "method": args.method, "loss": args.loss,
                         **meaning(profiles, args.loss), "dp": model.cfg.dp,
                         "turbulence": args.turbulence, "sphere_diameter": args.sphere_diameter,
                         "wall_seconds": wall,
                         "references": sorted({p.reference for p in profiles})}
    figs = write_outputs(out, profiles, results, study)
    if res is not None:
        figs.append(write_resolution(out, res, results))
    _say(args, table(results))
    _say_intervals(args, results)
    for r in results:
        if "fell back" in r.note or not r.ok:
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


def resolution_ladder(args, profiles, *, dp, scheme, near_bed, known=None, continuum=None):
    """The lattice column's R_d at the ladder's d_p and at dp, and the continuum's
    (calibration/resolution.py; known, continuum: what is already calibrated, as
    `resolution.ladder` takes them)."""
    from calibration import resolution

    say = None if args.quiet else (lambda *m: print(*m, flush=True))
    return resolution.ladder(profiles, loss=args.loss, turbulence=args.turbulence, scheme=scheme,
                             near_bed=near_bed, dps=sorted(set(resolution.LADDER) | {dp}),
                             known=known, continuum=continuum, log=say)


def annotate(args, profiles, results, res, *, dp, scheme, near_bed, other, carry=True):
    """Adds the resolution interval and the datum sensitivity to each result's `extra` (the
    columns of calibration.csv; calibration/resolution.py).

    other(profiles) calibrates the profiles read in the other datum with the same model (the
    column levels) or is None: then the other datum's R_d is the answer times the lattice
    column's own ratio between the datums at dp (the 2D level), labelled an estimate. carry:
    the answer is a lattice-like model at dp, whose d_p -> 0 correction is the ladder's ratio
    (lattice, 2D); else (the continuum) its interval is taken against the limit itself."""
    from calibration import fit, resolution

    flipped = resolution.other_datum(profiles)
    if other is not None:
        rd_other = np.array([r.rd for r in other(flipped)])
        how = "calibrated with the same model"
    else:  # the 2D answer times the lattice column's ratio between the datums at its d_p
        lat = res.column(dp)  # (the ladder's compiled program)
        lat_other = np.array([r.rd for r in fit.sweep(lat, flipped, loss=args.loss)])
        rd_other = np.array([r.rd * o / res.at(i, dp) for i, (r, o) in
                             enumerate(zip(results, lat_other, strict=True))])
        how = "estimated: this R_d times the lattice column's ratio between the datums"
    for i, r in enumerate(results):
        if carry:
            r0, err = res.carried(i, r.rd, dp)
            lo, hi = res.interval(i, r.rd, dp)
        else:
            r0, err = float(res.limit[i]), float(res.limit_err[i])
            lo, hi = min(r.rd, r0 - err), max(r.rd, r0 + err)
        r.extra.update({
            "dp": dp, "R_d_res_lo": lo, "R_d_res_hi": hi, "R_d_dp0": r0, "R_d_dp0_err": err,
            "R_d_lattice_dp": res.at(i, dp), "R_d_continuum": float(res.continuum[i]),
            "other_datum": flipped[i].datum.reference, "R_d_other_datum": float(rd_other[i]),
            "R_d_other_datum_is": how})


def _say_intervals(args, results):
    """The intervals of each answer, when the ladder ran (calibration/resolution.py)."""
    if not results or "R_d_res_lo" not in results[0].extra:
        return
    _say(args, "R_d [mm]: the answer at its d_p; the resolution interval (the answer and the"
               " converged R_d); R_d extrapolated to d_p -> 0; R_d under the other datum")
    for r in results:
        e = r.extra
        ens = (f"  members {1e3 * e['R_d_lo']:.3f} .. {1e3 * e['R_d_hi']:.3f}"
               if "R_d_lo" in e and np.isfinite(e["R_d_lo"]) else "")
        _say(args, f"  {r.profile.test_id:>9} {1e3 * r.rd:7.3f}  resolution"
                   f" {1e3 * e['R_d_res_lo']:.3f} .. {1e3 * e['R_d_res_hi']:.3f}  d_p -> 0:"
                   f" {1e3 * e['R_d_dp0']:.3f} +- {1e3 * e['R_d_dp0_err']:.3f}  {e['other_datum']}"
                   f" datum {1e3 * e['R_d_other_datum']:.3f}{ens}")


