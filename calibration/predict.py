"""A fitted roughness law used for a flow that was not measured (`jaxsph predict`, and `jaxsph run
--depth H --slope S0` without --rd).

A law file (`law.json`, written by `jaxsph calibrate --law FORM`; the shipped ones in
`jaxsph/data/`) holds the law's form and parameters, their covariance, the residual spread and
its degrees of freedom, the ranges of H, S0 and d_s it was fitted over, and the model, d_p, datum
and loss it was fitted with. For a new flow it gives R_d = R(theta; H, S0, d_s); U is that
model's column at R_d (the lattice or continuum column; a 2D law's U comes from the lattice column
at the 2D d_p, times the median 2D/column ratio of its fitting tests, `u_correction`), with the
predictive intervals of `calibration.laws` (the residual spread included). A flow asked about
with another d_s, datum or d_p than the law's is refused unless forced; H or S0 outside the
fitted ranges gets a warning that the prediction is an extrapolation.

    law = load_law()                                        # the shipped column law
    p = predict_flow(law, depth=0.065, slope=0.0035)        # R_d, U, intervals, profile
    h = normal_depth(law, discharge=0.02, slope=0.003)      # H for q = U H [m^2/s]
"""

from __future__ import annotations

import dataclasses
import json
from importlib import resources

import numpy as np

from calibration import laws
from calibration.curves import Flow

LAW_FILES = {"column": "law.json", "sph": "law_2d.json"}


class LawError(ValueError):
    """A law file that cannot be used, or a flow it must not be used for; says why."""


@dataclasses.dataclass(frozen=True)
class Law:
    """A law file's content: the fit and what it was fitted with (`meta`), and its path."""

    fit: laws.Fit
    meta: dict
    path: str

    @property
    def label(self) -> str:
        v = ", ".join(f"{k} = {val:.4g}" for k, val in self.fit.form.values(self.fit.theta).items())
        return (f"{self.fit.form.name} law {self.fit.form.formula} ({v}); fitted to"
                f" {len(self.meta.get('fit_tests', []))} tests, {self.meta['model']} model,"
                f" d_p = {self.meta['dp']} m, datum {self.meta['datum']}, loss"
                f" {self.meta['loss']} ({self.path})")


REQUIRED = ("form", "theta", "jtj_inv", "s", "dof", "ranges", "model", "dp", "datum", "loss",
            "sphere_diameter")


def write_law(path, fit: laws.Fit, meta: dict) -> str:
    """law.json: the fit (`Fit.as_dict`) and `meta` (model, dp, datum, ...)."""
    with open(path, "w") as f:
        json.dump({**fit.as_dict(), **meta}, f, indent=1)
    return str(path)


def load_law(path=None, level: str = "column") -> Law:
    """A law file (None: the shipped one of the level, "column" or "sph"); LawError says what is
    wrong with a file that is missing or malformed."""
    if path is None:
        ref = resources.files("jaxsph").joinpath("data", LAW_FILES[level])
        path, text = f"jaxsph/data/{LAW_FILES[level]} (shipped)", ref.read_text()
    else:
        try:
            with open(path) as f:
                text = f.read()
        except OSError as e:
            raise LawError(f"cannot read the law file {path!r}: {e.strerror}; give a law.json"
                           " written by `jaxsph calibrate --law FORM`") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise LawError(f"the law file {path!r} is not JSON ({e.msg} at line {e.lineno});"
                       " give a law.json written by `jaxsph calibrate --law FORM`") from None
    missing = [k for k in REQUIRED if not isinstance(d, dict) or k not in d]
    if missing:
        raise LawError(f"the law file {path!r} lacks {', '.join(missing)}: it is not a law"
                       " written by `jaxsph calibrate --law FORM`")
    try:
        fit = laws.Fit.from_dict(d)
        if fit.theta.shape != (len(fit.form.params),) or fit.jtj_inv.shape != (
                len(fit.form.params),) * 2:
            raise ValueError(f"{fit.form.name} needs {len(fit.form.params)} parameters")
    except (ValueError, TypeError, KeyError) as e:
        raise LawError(f"the law file {path!r} is malformed: {e}") from None
    if fit.form.predicts != "R_d":
        raise LawError(f"{path!r} holds the {fit.form.name} baseline, which predicts U without"
                       " R_d; give a roughness law (constant, depth, depth-slope, submergence)")
    return Law(fit=fit, meta=d, path=str(path))


def check_flow(law: Law, *, depth, slope, sphere_diameter, datum: str, datum_offset=0.0,
               dp=None, force: bool = False) -> list[str]:
    """Warnings for a flow (extrapolation); LawError for a d_s, datum or d_p other than the law's
    (unless force, when they are warnings too)."""
    m, warn, bad = law.meta, [], []
    if not np.isclose(sphere_diameter, m["sphere_diameter"]):
        bad.append(f"d_s = {sphere_diameter} m, the law's bed has d_s = {m['sphere_diameter']} m")
    if datum != m["datum"] or not np.isclose(datum_offset, m.get("datum_offset", 0.0)):
        bad.append(f"datum {datum} (offset {datum_offset} m), the law's depths are read from"
                   f" the {m['datum']} datum (offset {m.get('datum_offset', 0.0)} m)")
    if dp is not None and not np.isclose(dp, m["dp"]):
        bad.append(f"d_p = {dp} m, the law's R_d is the {m['model']} model's at d_p = {m['dp']} m")
    if bad and not force:
        raise LawError("the law does not apply: " + "; ".join(bad) + ". Use a law fitted at"
                       " these settings (--law FILE), give --rd, or --force-law to use it anyway")
    warn += [f"forced: {b}" for b in bad]
    for name, v in (("H", depth), ("S0", slope)):
        lo, hi = law.fit.ranges[name]
        if not lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9):
            warn.append(f"{name} = {v:g} lies outside the fitted range {lo:g} .. {hi:g}: the"
                        " prediction is an extrapolation")
    return warn


def _flow(depth, slope, sphere_diameter) -> Flow:
    n = np.size(depth)
    return Flow(test_id=("flow",) * n, role=("-",) * n, depth=np.atleast_1d(depth).astype(float),
                slope=np.broadcast_to(slope, (n,)).astype(float),
                sphere_diameter=np.broadcast_to(sphere_diameter, (n,)).astype(float),
                u_data=np.full(n, np.nan))


def column_model(law: Law, profiles):
    """The column model that gives a law's U (module docstring)."""
    from calibration.models import ColumnModel, column_depth
    from jaxsph.columns import ColumnConfig

    m = law.meta
    level = m.get("predict_model", m["model"])
    dp = m.get("predict_dp", m["dp"])
    kw = {"scheme": m.get("scheme", "consistent")} if level == "lattice" else {}
    return ColumnModel(ColumnConfig(model=level, dp=dp, max_depth=column_depth(profiles),
                                    turbulence=m.get("turbulence", "mixing-length"), **kw))


def _profiles(law: Law, depth, slope):
    from calibration.data import new_flow

    return [new_flow(float(h), float(slope), sphere_diameter=law.meta["sphere_diameter"],
                     datum=law.meta["datum"]) for h in np.atleast_1d(depth)]


def predict_flow(law: Law, *, depth: float, slope: float, profile: bool = True) -> dict:
    """R_d, U and its 68 % and 90 % intervals (and the column's profile) for a flow; the column
    in float64 whatever the caller's default, so that a prediction does not depend on it (in
    float32 it agrees to 1.3e-6: measured at H = 65 mm, S = 0.0035)."""
    import jax

    with jax.enable_x64(True):
        return _predict_flow(law, depth=depth, slope=slope, profile=profile)


def _predict_flow(law: Law, *, depth: float, slope: float, profile: bool) -> dict:
    from calibration import curves

    profs = _profiles(law, depth, slope)
    model = column_model(law, profs)
    flows = _flow(depth, slope, law.meta["sphere_diameter"])
    rd, drd = law.fit.form.rd(law.fit.theta, flows)
    rd0, u, du = curves.bulk_curves_at(model, profs, rd)
    u = u * law.meta.get("u_correction", 1.0)
    du = du * law.meta.get("u_correction", 1.0)
    g = du[:, None] * drd / u[:, None]
    rel = law.fit.s * np.sqrt(1 + np.einsum("ip,pq,iq->i", g, law.fit.jtj_inv, g))
    from scipy.stats import t as student_t

    out = {"depth": float(depth), "slope": float(slope), "R_d": float(rd[0]), "U": float(u[0]),
           "rel_sd": float(rel[0])}
    for level in laws.LEVELS:
        q = student_t.ppf(0.5 + level / 2, law.fit.dof)
        tag = "" if level == 0.9 else "68"
        out[f"U_lo{tag}"], out[f"U_hi{tag}"] = (float(u[0] * (1 - q * rel[0])),
                                              float(u[0] * (1 + q * rel[0])))
    if profile:
        z, uz = model.profile(float(rd[0]), profs[0])
        out["z"], out["u"] = z, uz * law.meta.get("u_correction", 1.0)
    return out


def normal_depth(law: Law, *, discharge: float, slope: float, bracket=None) -> dict:
    """The depth H whose predicted U H equals the discharge q per unit width [m^2/s], and the
    depths at the U bounds (the interval of H), by root finding on the column (scipy's brentq)."""
    from scipy.optimize import brentq

    lo_h, hi_h = bracket or law.fit.ranges["H"]
    lo_h, hi_h = 0.5 * lo_h, 2.0 * hi_h
    out = {}
    for key in ("U", "U_lo", "U_hi", "U_lo68", "U_hi68"):
        def f(h, key=key):
            return predict_flow(law, depth=h, slope=slope, profile=False)[key] * h - discharge

        try:
            out[key] = brentq(f, lo_h, hi_h, xtol=1e-6)
        except ValueError:
            raise LawError(f"no depth between {lo_h:g} and {hi_h:g} m carries q = {discharge:g}"
                           f" m^2/s at S0 = {slope:g} under this law") from None
    # a larger U carries q at a smaller depth: the U bounds give the H bounds the other way round
    return {"H": out["U"], "H_lo": out["U_hi"], "H_hi": out["U_lo"], "H_lo68": out["U_hi68"],
            "H_hi68": out["U_lo68"], **predict_flow(law, depth=out["U"], slope=slope)}


def law_rd_for_run(args, spec, dp: float, level: str) -> float:
    """`jaxsph run --depth H --slope S0` without --rd: R_d from the law (--law FILE, else the
    shipped one of the level), printed with the law and its predicted U; LawError if the law
    does not apply."""
    law = load_law(getattr(args, "law", None), level)
    for w in check_flow(law, depth=spec.depth, slope=spec.slope,
                        sphere_diameter=args.sphere_diameter, datum=spec.datum,
                        datum_offset=spec.datum_offset,
                        dp=dp if law.meta["model"] == "sph" or level == "sph" else None,
                        force=getattr(args, "force_law", False)):
        print(f"warning: {w}")
    p = predict_flow(law, depth=spec.depth, slope=spec.slope, profile=False)
    print(f"R_d = {1e3 * p['R_d']:.3f} mm from the {law.label}")
    print(describe(p))
    return p["R_d"]


def describe(p: dict) -> str:
    return (f"predicted U = {p['U']:.4f} m/s (68 %: {p['U_lo68']:.4f} .. {p['U_hi68']:.4f};"
            f" 90 %: {p['U_lo']:.4f} .. {p['U_hi']:.4f} m/s, the residual spread of the law's"
            " fit included)")


def predict_main(args) -> int:
    """`jaxsph predict`: U and the profile for a flow, or the normal depth for a discharge."""
    import csv
    import sys

    import jax

    jax.config.update("jax_enable_x64", True)
    try:
        law = load_law(args.law, "column")
        if (args.depth is None) == (args.discharge is None):
            raise LawError("give either --depth H or --discharge q (m^2/s per unit width),"
                           " with --slope S0")
        if args.slope is None or not args.slope > 0:
            raise LawError("--slope S0 must be given and positive (e.g. --slope 0.0035)")
        if args.discharge is not None and not args.discharge > 0:
            raise LawError(f"--discharge {args.discharge} must be a positive q in m^2/s")
        if args.depth is not None and not args.depth > 0:
            raise LawError(f"--depth {args.depth} must be a positive H in m")
        probe = args.depth if args.depth is not None else float(np.mean(law.fit.ranges["H"]))
        warnings = check_flow(law, depth=probe, slope=args.slope,
                              sphere_diameter=args.sphere_diameter, datum=args.datum,
                              datum_offset=args.datum_offset, dp=args.dp, force=args.force_law)
        if args.depth is not None:
            p = predict_flow(law, depth=args.depth, slope=args.slope)
        else:
            p = normal_depth(law, discharge=args.discharge, slope=args.slope)
            warnings = check_flow(law, depth=p["H"], slope=args.slope,
                                  sphere_diameter=args.sphere_diameter, datum=args.datum,
                                  datum_offset=args.datum_offset, dp=args.dp, force=True)
    except LawError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"warning: {w}")
    print(f"law: {law.label}")
    if args.discharge is not None:
        print(f"normal depth for q = {args.discharge:g} m^2/s at S0 = {args.slope:g}: H ="
              f" {p['H']:.4f} m (68 %: {p['H_lo68']:.4f} .. {p['H_hi68']:.4f}; 90 %:"
              f" {p['H_lo']:.4f} .. {p['H_hi']:.4f} m)")
    print(f"H = {p['depth']:.4f} m, S0 = {p['slope']:g}: R_d = {1e3 * p['R_d']:.3f} mm, "
          + describe(p))
    out = args.out or f"predict_H{p['depth']:.4g}_S{p['slope']:g}.csv"
    with open(out, "w", newline="") as f:
        f.write(f"# jaxsph predict: {law.label}\n")
        for k in ("depth", "slope", "R_d", "U", "U_lo68", "U_hi68", "U_lo", "U_hi", "H_lo",
                  "H_hi", "H_lo68", "H_hi68"):
            if k in p:
                f.write(f"# {k} = {p[k]:.6g}\n")
        f.write(f"# z: m above the datum ({law.meta['datum']}); u: m/s, the"
                f" {law.meta.get('predict_model', law.meta['model'])} column at R_d\n")
        w = csv.writer(f)
        w.writerow(["z", "u"])
        for zi, ui in zip(p["z"], p["u"], strict=True):
            w.writerow([f"{zi:.6g}", f"{ui:.6g}"])
    print(f"wrote {out}")
    return 0
