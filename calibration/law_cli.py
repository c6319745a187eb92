"""`jaxsph calibrate --law FORM`: a roughness law across tests, fitted in U and checked on tests
its fit did not see (calibration/laws.py, calibration/validation.py).

    jaxsph calibrate --law depth                           # fit the role-C tests, predict V
    jaxsph calibrate --law all --cross-validate            # every form, leave-one-out and more
    jaxsph calibrate --law default --fit-tests all         # the declared rule's law on all 12
    jaxsph calibrate --law default --model sph --from DIR  # at the 2D level, from a 2D calibration

Writes DIR/law.json (the law of FORM, or of the declared rule for `default`, fitted to the
fitting tests), DIR/validation.csv (one row per test: fitted or predicted, U, its intervals, R_d),
DIR/laws.csv (every form and baseline under every validation scheme), DIR/law_validation.png, and
prints a summary per form. With --model sph the curves U_i(R_d) are the lattice column at the 2D
d_p corrected to a finished 2D calibration's U and dU/dR_d (`--from DIR`, made by `jaxsph
calibrate --model sph --method gradient --out DIR`; calibration/curves.py).
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np

from calibration import laws, validation

LAW_CHOICES = ("default", "all", *laws.FORMS)
SCHEMES = ("split", "leave-one-out", "leave-slope-out", "nested")  # laws.csv's schemes


def add_options(c) -> None:
    """The law options of `jaxsph calibrate` (jaxsph/cli.py's parser)."""
    g = c.add_argument_group("roughness laws across tests (--law)")
    g.add_argument("--law", default=None, choices=LAW_CHOICES,
                   help="fit a law R_d(H, S0, d_s) to the measured U of the fitting tests at once"
                        " and predict the others: constant, depth (R_d/H = a H^b), depth-slope"
                        " (a H^b S0^c), submergence (R_d/d_s levelling off with H/d_s), default"
                        " (the declared selection rule), or all (every form reported)")
    g.add_argument("--fit-tests", default=None,
                   help="with --law: comma-separated ids of the fitting tests, or all (default:"
                        " the reference study's role-C tests)")
    g.add_argument("--cross-validate", action="store_true",
                   help="with --law: also leave-one-out over the tests, leave one slope series"
                        " out, and the default rule's nested leave-one-out")
    g.add_argument("--from", dest="from_dir", default=None, metavar="DIR",
                   help="with --law --model sph: a finished 2D calibration's output folder"
                        " (calibration.csv with R_d, U_model and, from --method gradient, dU_dRd)")
    g.add_argument("--verify-2d", action="store_true",
                   help="with --law --model sph: run one 2D stage (the calibration's ensembles)"
                        " at each test's predicted R_d and report the 2D U beside the law's"
                        " (validation.csv's U_2d)")


def curves_for(args, profiles, build_model, bad):
    """The tests' U_i(R_d) at the chosen level, and a description of the model for law.json."""
    from calibration import curves

    level = args.model or "lattice"
    if level == "column":
        level = "continuum"
    if level != "sph":
        model = build_model(level, args, profiles)
        meta = {"model": level, "dp": model.cfg.dp, "scheme": getattr(model.cfg, "scheme", None),
                "turbulence": args.turbulence}
        return curves.column_curves(model, profiles), meta
    if args.from_dir is None:
        raise bad("--law --model sph needs a finished 2D calibration to correct the column to:"
                  " run `jaxsph calibrate --model sph --method gradient --out DIR`, then give"
                  " --from DIR")
    rec = _read_2d(os.path.join(args.from_dir, "calibration.csv"), profiles, bad)
    from calibration.corrected import low_fidelity
    from calibration.ensemble import EnsembleSettings

    dp = rec["dp"]
    args.dp = dp
    col = curves.column_curves(low_fidelity(EnsembleSettings(dp=dp), profiles), profiles)
    dudr = rec["dU_dRd"]
    note = "value and slope (dU_dRd of the 2D runs)"
    if np.any(~np.isfinite(dudr)):  # a multi-fidelity record has no 2D slope: the column's
        dudr = np.where(np.isfinite(dudr), dudr,
                        col.u(rec["R_d"])[1] * rec["U_model"] / col.u(rec["R_d"])[0])
        note = "value only where the record has no dU_dRd (the column's slope there)"
    c2 = curves.corrected_curves(col, rec["R_d"], rec["U_model"], dudr,
                                 source=f"2D solver at d_p = {dp} m: the lattice column corrected"
                                        f" to {args.from_dir}'s 2D runs, {note}")
    ratio = rec["U_model"] / col.u(rec["R_d"])[0]
    meta = {"model": "sph", "dp": dp, "scheme": "consistent", "turbulence": args.turbulence,
            "predict_model": "lattice", "predict_dp": dp,
            "u_correction": float(np.median(ratio)), "from": args.from_dir,
            "u_correction_range": [float(ratio.min()), float(ratio.max())]}
    return c2, meta


def _read_2d(path, profiles, bad) -> dict:
    try:
        with open(path, newline="") as f:
            rows = {r["test_id"]: r for r in csv.DictReader(f)}
    except OSError as e:
        raise bad(f"cannot read {path!r}: {e.strerror}; --from takes the output folder of"
                  " `jaxsph calibrate --model sph`") from None
    missing = [p.test_id for p in profiles if p.test_id not in rows]
    if missing:
        raise bad(f"{path} has no row for {', '.join(missing)}")
    sel = [rows[p.test_id] for p in profiles]
    if any(r.get("model") != "sph" for r in sel):
        raise bad(f"{path} is not a 2D calibration (--model sph)")
    if any(r.get("datum") != p.datum.reference for r, p in zip(sel, profiles, strict=True)):
        raise bad(f"{path} was calibrated in another datum than --datum"
                  f" {profiles[0].datum.reference}")

    def col(k):
        return np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in sel])

    return {"R_d": col("R_d"), "U_model": col("U_model"), "dU_dRd": col("dU_dRd"),
            "dp": float(sel[0]["dp"])}


def fit_ids(args, profiles, bad) -> list[str]:
    ids = [p.test_id for p in profiles]
    if args.fit_tests is None:
        chosen = [p.test_id for p in profiles if p.role == "C"]
        return chosen or ids
    if args.fit_tests.strip().lower() == "all":
        return ids
    chosen = [t.strip().upper() for t in args.fit_tests.split(",") if t.strip()]
    missing = [t for t in chosen if t not in ids]
    if missing:
        raise bad(f"--fit-tests names {', '.join(missing)}, not among the tests calibrated"
                  f" ({', '.join(ids)}); widen --tests or drop them")
    return chosen


def run_laws(args, profiles, build_model, say, bad) -> int:
    """`jaxsph calibrate --law`: fits, validation, outputs (module docstring)."""
    if any(not p.measured_bulk for p in profiles) or len(profiles) < 3:
        raise bad("--law fits a law across flume tests with measured U (at least three; the"
                  " twelve by default); a single --profile has no law to fit")
    out = args.out or "calibration_out"
    os.makedirs(out, exist_ok=True)
    curves, meta = curves_for(args, profiles, build_model, bad)
    fit_set = fit_ids(args, profiles, bad)
    folds = {"split": validation.split(curves, fit_set)}
    fit_idx = folds["split"][0][0]
    if args.cross_validate:
        folds["leave-one-out"] = validation.leave_one_out(len(profiles))
        folds["leave-slope-out"] = validation.leave_slope_out(curves)
    requested = (list(laws.FORMS) if args.law == "all" else
                 [] if args.law == "default" else [args.law])
    chosen, rms = validation.select(curves, fit_idx)
    say(f"the declared rule picks {chosen.name} on the {len(fit_idx)} fitting tests"
        f" (leave-one-out RMS U error: "
        + ", ".join(f"{k} {100 * v:.1f} %" for k, v in rms.items()) + ")")
    names = list(dict.fromkeys(requested + [chosen.name] + list(laws.BASELINES)))
    table, preds = [], {}
    for name in names:
        f = laws.form(name)
        for scheme, fl in folds.items():
            preds[name, scheme] = validation.predict_folds(f, curves, fl)
            table.append({"form": name, "scheme": scheme, "n_params": len(f.params),
                          **validation.score(curves, preds[name, scheme])})
            if scheme == "leave-slope-out":  # each series predicted from the other slopes
                for _, pred_idx in fl:
                    one = {int(i): preds[name, scheme][int(i)] for i in pred_idx
                           if int(i) in preds[name, scheme]}
                    table.append({"form": name, "n_params": len(f.params),
                                  "scheme": f"S0 = {curves.flows.slope[pred_idx[0]]:g} out",
                                  **validation.score(curves, one)})
    if args.cross_validate:
        preds["default", "nested"] = validation.nested_leave_one_out(curves)
        table.append({"form": "default", "scheme": "nested",
                      **validation.score(curves, preds["default", "nested"])})
    law_form = chosen if args.law in ("default", "all") else laws.FORMS[args.law]
    fit = laws.fit_law(law_form, curves, fit_idx)
    check = _check_curves(curves, fit, build_model, args, profiles, meta)
    rd_own = curves.calibrated()
    meta.update({"datum": profiles[0].datum.reference, "datum_offset": profiles[0].datum.offset,
                 "loss": "bulk: least squares on the relative U errors of the fitting tests",
                 "sphere_diameter": float(profiles[0].sphere_diameter),
                 "fit_tests": fit_set, "curves": curves.source,
                 "curves_error": check, "rule": validation.RULE,
                 "fitted_residuals": dict(zip([curves.flows.test_id[i] for i in fit_idx],
                                       fit.residuals.tolist(), strict=True)),
                 "scores": [r for r in table if r["form"] in (law_form.name, "default")]})
    from calibration.predict import write_law

    write_law(os.path.join(out, "law.json"), fit, meta)
    scheme = "nested" if args.cross_validate and args.law in ("default", "all") else (
        "leave-one-out" if args.cross_validate else "split")
    key = ("default", "nested") if scheme == "nested" else (law_form.name, scheme)
    base = preds["ferguson", scheme if scheme != "nested" else "leave-one-out"]
    fitted = (fit.predict(curves, fit_idx), fit) if scheme == "split" else None
    rows = validation.rows(curves, preds[key], fitted=fitted, rd_calibrated=rd_own,
                           baseline=base)
    columns = validation.VALIDATION_COLUMNS
    if getattr(args, "verify_2d", False) and meta["model"] == "sph":
        say(verify_2d(rows, profiles, meta["dp"], os.path.join(out, "2d")))
        columns = columns + ("U_2d", "U_2d_error", "U_2d_spread")
    _write_csv(os.path.join(out, "validation.csv"), rows, columns)
    _write_csv(os.path.join(out, "laws.csv"), table, list(dict.fromkeys(
        k for r in table for k in r)))
    from calibration import plots

    title = f"{key[0]} law, {scheme} ({meta['model']}, d_p = {meta['dp']} m)"
    fig = plots.law_validation(rows, os.path.join(out, "law_validation.png"), title=title)
    plots.law_residuals(rows, os.path.join(out, "law_residuals.png"), title=title)
    say(summary(table, fit, meta, check))
    say(f"wrote {os.path.join(out, 'law.json')}, validation.csv ({scheme}), laws.csv, {fig},"
        " law_residuals.png")
    return 0


def verify_2d(rows, profiles, dp, workdir) -> str:
    """One 2D stage at each row's predicted R_d (`calibration.ensemble.run_ensemble`, the 2D
    calibration's settings at d_p): the rows gain U_2d, its error against the measured U and
    the members' spread; returns a summary."""
    from calibration.calibrate2d import specs_at
    from calibration.ensemble import EnsembleSettings, run_ensemble

    by_id = {p.test_id: p for p in profiles}
    sel = [by_id[r["test_id"]] for r in rows]
    os.makedirs(workdir, exist_ok=True)
    res = run_ensemble(specs_at(sel, [r["R_d_predicted"] for r in rows]),
                       EnsembleSettings(dp=dp), workdir=workdir, label="law check")
    for i, r in enumerate(rows):
        s = res.summary(i)
        r["U_2d"], r["U_2d_spread"] = s["U"], s["U_spread"]
        r["U_2d_error"] = s["U"] / r["U_data"] - 1.0
    e2 = np.array([r["U_2d_error"] for r in rows])
    gap = np.array([r["U_predicted"] / r["U_2d"] - 1.0 for r in rows])
    return (f"2D runs at the predicted R_d: |U_2d / U_data - 1| mean {100 * np.mean(abs(e2)):.1f}"
            f" %, max {100 * np.max(abs(e2)):.1f} %; the law's U within"
            f" {100 * np.max(abs(gap)):.2f} % of the 2D runs' (mean {100 * np.mean(abs(gap)):.2f}"
            " %)")


def _check_curves(curves, fit, build_model, args, profiles, meta) -> float:
    """The interpolated U against the model itself at the fitted law's R_d (column levels)."""
    if meta["model"] == "sph":
        return float("nan")
    from calibration.curves import bulk_curves_at

    rd = fit.form.rd(fit.theta, curves.flows)[0]
    model = build_model(meta["model"], args, profiles)
    _, u_model, _ = bulk_curves_at(model, profiles, rd)
    return float(np.max(np.abs(curves.u(rd)[0] / u_model - 1.0)))


def summary(table, fit, meta, check) -> str:
    lines = [f"{'form':>12} {'scheme':>15} {'n':>3} {'mean':>6} {'median':>6} {'max':>6}"
             f" {'worst':>9} {'68 %':>6} {'90 %':>6} {'half-w 90':>9} {'IS 90':>6}"]
    for r in table:
        if not r.get("n"):
            continue
        lines.append(f"{r['form']:>12} {r['scheme']:>15} {r['n']:3d}"
                     f" {100 * r['mean_abs_U_error']:5.1f}% {100 * r['median_abs_U_error']:5.1f}%"
                     f" {100 * r['max_abs_U_error']:5.1f}% {r['worst']:>9}"
                     f" {r['covered_68']:2d}/{r['n']:<3d} {r['covered_90']:2d}/{r['n']:<3d}"
                     f" {100 * r['mean_half_width_90']:8.1f}% {r['interval_score_90']:6.3f}")
    v = ", ".join(f"{k} = {x:.4g}" for k, x in fit.form.values(fit.theta).items())
    lines.append(f"law.json: {fit.form.name}, {fit.form.formula}: {v}; residual spread s ="
                 f" {100 * fit.s:.1f} % of U ({fit.dof} degrees of freedom); {meta['model']}"
                 f" model, d_p = {meta['dp']} m, datum {meta['datum']}"
                 + ("" if not np.isfinite(check) else
                    f"; U_i(R_d) interpolated within {check:.1e} of the model"))
    lines.append("U errors are |U_predicted / U_data - 1| on the tests each fold did not fit;"
                 " 68 % and 90 %: the measured U inside the predictive intervals")
    return "\n".join(lines)


def _write_csv(path, rows, columns):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, list | dict) else v)
                        for k, v in r.items()})
    return path
