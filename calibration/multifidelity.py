"""Calibrating R_d with the 2D particle solver: a multi-fidelity search, and a plain 2D sweep.

    results = search(profiles, EnsembleSettings(dp=0.004), workdir="out")   # a few 2D stages
    results = sweep2d(profiles, EnsembleSettings(dp=0.004), factors=(0.6, 0.8, 1, 1.25, 1.5))

**The search (Choice).** The cheap model is the consistent scheme's own 1D reduction, the
mirrored SPH lattice column at the same d_p (`ColumnConfig(model="lattice",
scheme="consistent")`): its steady profile u_c(R, z), and its exact dependence on R_d, cost
milliseconds. The 2D solver is its expensive correction:

1. R_0 = the column's own calibration (`fit.sweep` of the column against the reference);
2. stage k runs the 2D ensemble at R_k (`ensemble.run_ensemble`) and measures the additive
   correction d_k(z) = u_2D(R_k, z) - u_c(R_k, z) at the reference elevations (and the same for
   the bulk velocity). With two or more stages the correction is interpolated linearly in R
   between them (a secant), else held constant;
3. R_(k+1) = the minimum over R of the loss of the corrected model u_c(R, z) + d(R, z), found on
   a dense grid of column evaluations (one vmapped call) and refined by a parabola;
4. a test stops at stage k when |R_(k+1) - R_k| is within `rd_tol` R_k, or when R_k lies inside
   the ensemble's interval (the members cannot tell R_k from the minimum); its answer is
   R_(k+1), the corrected model's minimum next to the last 2D run (`R_d_run`, within rd_tol of
   it, whose profile and metrics are the ones reported). Only the tests that have not stopped
   run the next stage, for at most `max_stages`.

**The interval.** Each member m gives its own correction d_(k,m) and its own minimiser R*_m of
the corrected model; (R_d_lo, R_d_hi) = (min, max) over the good members, each taken at its
run's estimated asymptote and at that estimate +- its error (`ensemble.asymptote`: a short run
that had not settled widens the interval by as much). It measures how much the answer depends
on the particle arrangement and the run's length, not the uncertainty of the reference data.

**The gradient method** (`method="gradient"`, `jaxsph calibrate --model sph --method gradient`)
is the same loop with step 3 replaced: each stage's runs carry their forward-mode derivative
(`jaxsph.tangents`, the particles' paths held: `GRADIENT_TANGENT`), and R_(k+1) is the Newton
step in ln R_d on the 2D flow itself (`newton_minima`); the Jacobian also gives the data's
interval (`data_interval`). Measured on the twelve tests at 4 mm: one stage each, within 0.27 %
of the search's R_d (docs/results.md, "Exact derivatives of the 2D steady flow").

**The sweep** runs the 2D ensemble at fixed multiples of the column's R_0 (one stage of tests x
R values) and takes the vertex of the parabola through the best point and its neighbours; it is
the plain method the search is compared with (`benchmarks/calibrate_2d.py`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax.numpy as jnp
import numpy as np

from calibration import fit, losses
from calibration.ensemble import DEFAULT_SETTINGS, EnsembleSettings, run_ensemble
from calibration.models import (
    ColumnModel,
    make_targets,
    max_model_depth,
    member_metrics,
    rd_upper,
)
from jaxsph.columns import ColumnConfig
from jaxsph.runner import ChannelSpec, column_depth_bucket

GRID = 97  # R values of the dense column grid of step 3
METHODS = ("multifidelity", "gradient")
# The gradient method's tangents (`jaxsph.tangents`): the particles' displacements pass no
# derivative. Measured (benchmarks/tangent_convergence.py, docs/results.md "Exact derivatives"):
# the exact tangent grows exponentially through the particles' paths (S003H80 from -20 to
# 1e22 1/s in 20 s, S002H60 to 1e11 in 30 s: the arrangement is chaotic), while with the paths
# held it stays within 1 % of the central difference of two runs at R_d (1 +- 1 %).
GRADIENT_TANGENT = {"positions": "frozen", "time_step": "frozen"}
# the stated noise of a reference whose own error is unknown (a reconstruction's measured U, or
# its assumed profile's points), as a fraction of its U, for the data's interval on R_d
DATA_NOISE = 0.01


def low_fidelity(settings: EnsembleSettings, profiles) -> ColumnModel:
    """The 2D scheme's 1D reduction at the settings' d_p (the cheap model of the search)."""
    depth_max = column_depth_bucket(max_model_depth(profiles))
    cfg = ColumnConfig(model="lattice", dp=settings.dp, turbulence=settings.turbulence,
                       max_depth=depth_max,
                       scheme="consistent" if settings.scheme == "consistent" else "k17",
                       **settings.near_bed())
    return ColumnModel(cfg=cfg, bucket=GRID, sweep_points=12)


def _specs(profiles, rd):
    return [ChannelSpec(depth=p.depth, slope=p.slope, rd=float(r), test_id=p.test_id,
                        bulk_velocity=p.bulk_velocity, datum=p.datum.reference,
                        datum_offset=p.datum.offset) for p, r in zip(profiles, rd, strict=True)]


@dataclasses.dataclass
class Corrected:
    """The corrected cheap model of one test: u_c(R, z) + d(R, z) (step 2 of the search)."""

    rd: list  # R_k of the 2D stages [m]
    du: list  # [M] corrections d_k(z) at the reference elevations [m/s]
    dbulk: list  # corrections of the bulk velocity [m/s]

    def at(self, r):
        """(d(r, z) [len(r), M], d_bulk(r) [len(r)]) by linear interpolation in R (constant
        beyond the stages' range: a secant is not extrapolated)."""
        r = np.atleast_1d(np.asarray(r, float))
        order = np.argsort(self.rd)
        x = np.asarray(self.rd, float)[order]
        du = np.asarray(self.du, float)[order]
        db = np.asarray(self.dbulk, float)[order]
        if len(x) == 1:
            return np.repeat(du, len(r), 0), np.repeat(db, len(r))
        out = np.stack([np.interp(r, x, du[:, j]) for j in range(du.shape[1])], -1)
        return out, np.interp(r, x, db)


def _grid(r_center, r_max):
    """GRID values of R over [r_center / 2, 2 r_center] (log-spaced), clipped to (0, r_max]."""
    g = r_center * np.exp(np.linspace(np.log(0.5), np.log(2.0), GRID))
    return np.minimum(g, r_max)


def corrected_minima(column, profile, corrections, loss: str, r_center: float) -> list:
    """The minimiser R* of the corrected model's loss for one test and each of `corrections`
    (`Corrected`), from one dense column grid around r_center (a single vmapped evaluation,
    shared by all corrections) and a parabola through the best three grid points."""
    weights = losses.loss_weights(loss)
    grid = _grid(r_center, rd_upper(profile))
    t = make_targets([profile], repeats=len(grid))
    ev = column.evaluate(grid, t, weights)
    n = len(profile.z)
    out = []
    for corr in corrections:
        du, db = corr.at(grid)
        u = ev.u_model.copy()
        u[:, :n] += du
        m = member_metrics(t, jnp.asarray(u), jnp.asarray(ev.metrics["U_model"] + db))
        obj = np.where(ev.ok, np.asarray(losses.objective(m, jnp.asarray(weights)), float),
                       np.inf)
        out.append(fit.refined_minimum(grid, obj, v_shaped=loss == "bulk")[0])
    return out


def newton_minima(stage, j, profile, loss: str, r: float) -> tuple[float, list, dict]:
    """The gradient method's step (module docstring): from one 2D stage with tangents, the next
    R of test j by Newton on the bulk loss's root U(R) = U_data, or Gauss-Newton on the
    profile's least squares (loss "mae": the squared misfit of the same points, whose minimum
    is near the MAE's where the misfit is small), from the members' mean and from each good
    member (at its asymptote and +- its error, as the search's interval). Returns (R_next,
    [R_next of each member variant], the Jacobian's record: dU/dR_d, du/dR_d at the points and
    the data's interval).

    The step is taken in ln R_d: R_next = R exp(-r / (R dU/dR_d)) (Newton on U(ln R)). Why: a
    rough-bed flow's velocities go as ln(z / k_s), so U is nearly linear in ln R_d and a step in
    ln R is nearly exact where a step in R overshoots (on the 5 %-biased stand-in of
    tests/test_calibration_2d.py: three stages in R, two in ln R)."""
    z = np.asarray(profile.z, float)
    t1 = make_targets([profile])
    members = stage.member_u_at(j, z)
    dmembers = stage.member_du_at(j, z)
    bulk = np.asarray(t1.comparable_bulk(jnp.asarray(stage.bulk[j]), jnp.asarray(members)))
    dbulk = np.asarray(t1.comparable_bulk(jnp.asarray(stage.dbulk[j]), jnp.asarray(dmembers)))
    u_ref, b_ref = np.asarray(profile.u, float), float(np.asarray(t1.bulk)[0])

    def step(u, du, b, db):
        """The next R: Newton (or Gauss-Newton) in ln R, the derivatives d/d(ln R) = R d/dR,
        the factor held within [1/4, 4] and R within the sphere."""
        if loss == "bulk":
            dlog = -(b - b_ref) / (r * db)
        else:
            res, j_log = u - u_ref, r * du
            dlog = -float(np.sum(j_log * res) / np.sum(j_log * j_log))
        return float(min(r * np.exp(np.clip(dlog, -np.log(4.0), np.log(4.0))),
                         rd_upper(profile)))

    good = stage.ok[j]
    u, du = members[good].mean(0), dmembers[good].mean(0)
    b, db = float(bulk[good].mean()), float(dbulk[good].mean())
    r_next = step(u, du, b, db)
    err = getattr(stage, "asymptote_err", None)
    err = np.zeros(stage.bulk.shape[1]) if err is None else np.nan_to_num(err[j])
    variants = [step((1 + sg * err[m]) * members[m], dmembers[m],
                     (1 + sg * err[m]) * bulk[m], dbulk[m])
                for m in np.flatnonzero(good)
                for sg in ((0.0, 1.0, -1.0) if err[m] > 0 else (0.0,))]
    jac = {"dU_dRd": db, "du_dRd": du, **data_interval(profile, loss, r_next, u, du, db, b_ref)}
    return r_next, variants, jac


def data_interval(profile, loss: str, r: float, u, du, db: float, b_ref: float) -> dict:
    """The data's interval on R_d from the Jacobian: R_d +- 2 sigma_R with the Gauss-Newton
    variance sigma_R^2 = sigma^2 / (J^T J) (J = dU/dR_d for the bulk loss, du(z_i)/dR_d at the
    reference's points for the profile's). sigma: a measured profile's residual standard
    deviation; for a reconstruction, whose own error is unknown, the stated DATA_NOISE of its U
    (the bulk loss: U's error; the profile loss: each point's)."""
    if loss == "bulk":
        sigma, jj = DATA_NOISE * abs(b_ref), db * db
        what = (f"stated: {100 * DATA_NOISE:g} % of U_data (the measured U's own error is not"
                " known)" if profile.reconstructed else
                f"stated: {100 * DATA_NOISE:g} % of the profile's depth mean")
    else:
        res = np.asarray(u) - np.asarray(profile.u, float)
        jj = float(np.sum(np.asarray(du) ** 2))
        if profile.reconstructed:
            sigma = DATA_NOISE * abs(b_ref)
            what = (f"stated: {100 * DATA_NOISE:g} % of U at each point (a reconstruction's"
                    " error is not known)")
        else:
            sigma = float(np.sqrt(np.sum(res**2) / max(len(res) - 1, 1)))
            what = "the residuals' standard deviation at the 2D run"
    s_r = sigma / np.sqrt(jj) if jj > 0 else np.inf
    return {"R_d_data_lo": r - 2 * s_r, "R_d_data_hi": r + 2 * s_r, "data_sigma": sigma,
            "data_sigma_is": what}


def _stage_metrics(stage, i, profile, weights):
    """The 2D stage's metrics for test i against its reference (member mean): the loss terms,
    U_model (the members' mean U over H above the datum, or for a profile's mean the same
    quadrature of the members' mean profile) and its spread."""
    z = np.asarray(profile.z, float)
    u2 = stage.u_at(i, z)
    t = make_targets([profile])
    summ = stage.summary(i)
    bulk = t.comparable_bulk(jnp.asarray([summ["U"]]), jnp.asarray(u2[None]))
    m = member_metrics(t, jnp.asarray(u2[None]), bulk)
    objective = losses.objective(m, jnp.asarray(weights))
    m = {k: float(np.asarray(v)[0]) for k, v in m.items()}
    m["objective"] = float(np.asarray(objective)[0])
    return m, u2, summ


def search(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *, loss: str | None = None,
           max_stages: int = 4, rd_tol: float = 0.02, workdir: str | None = None, log=print,
           rd0=None, method: str = "multifidelity", tangent_options: dict | None = None):
    """Calibrates every profile with the 2D solver by the multi-fidelity search (module
    docstring). Returns a list of `fit.Calibration` (its method: "multifidelity" or "gradient")
    whose `extra` holds R_d_lo, R_d_hi, R_d_run, U_spread, members, sim_time and stages (and, for
    the gradient method, dU_dRd and the data's interval), and whose history holds every stage's
    R, 2D metrics and predicted next R.

    Args:
      profiles: `calibration.data.Profile` list (their sphere diameters must agree).
      settings: the 2D runs (EnsembleSettings).
      loss: "mae" or "bulk" (losses.loss_weights); None: `losses.default_loss`.
      max_stages: 2D stages at most per test.
      rd_tol: a test stops when the next R would move by less than rd_tol R (or lies inside
        the ensemble's interval).
      workdir: folder for the checkpoints and stage records (None: none); a rerun with the same
        folder and inputs resumes (finished stages are read back, not rerun).
      log: progress lines (None: silent).
      rd0: start values [m] per profile (default: the column's own calibration).
      method: "multifidelity" (the next R from the corrected column) or "gradient" (from the
        2D runs' own derivative, `newton_minima`); both share this loop, its stopping rule and
        its outputs.
      tangent_options: the tangent runs' options (`ensemble.run_ensemble`; method gradient).
    """
    if method not in METHODS:
        raise ValueError(f"unknown 2D method {method!r}; expected one of {', '.join(METHODS)}")
    gradient = method == "gradient"
    if gradient and tangent_options is None:
        tangent_options = GRADIENT_TANGENT
    settings.check()
    say = log or (lambda *a: None)
    ds = {p.sphere_diameter for p in profiles}
    if len(ds) > 1:
        raise ValueError(f"the profiles of one 2D calibration must share the sphere diameter;"
                         f" got {sorted(ds)} m. Calibrate them in separate runs")
    column = low_fidelity(settings, profiles)
    column.check(profiles)
    loss = loss or losses.default_loss(profiles)
    weights = losses.loss_weights(loss)
    t0 = time.perf_counter()
    if rd0 is None:
        col = fit.sweep(column, profiles, loss=loss)
        rd = np.array([c.rd for c in col])
        say("start: the mirrored lattice column's own calibration, R_d = "
            + ", ".join(f"{p.test_id} {1e3 * r:.2f} mm" for p, r in zip(profiles, rd,
                                                                        strict=True)))
    else:
        rd = np.asarray(rd0, float)
    nt = len(profiles)
    corr = [Corrected([], [], []) for _ in range(nt)]
    hist = [{"rd": [], "objective": [], "U_model": [], "U_spread": [], "predicted": [],
             "lo": [], "hi": [], "members_ok": [], **({"dU_dRd": []} if gradient else {})}
            for _ in range(nt)]
    jacobian = [None] * nt
    done = np.zeros(nt, bool)
    answer = [None] * nt
    wall_2d, cpu_2d, sim = 0.0, 0.0, np.zeros(nt)
    steps = np.zeros(nt, np.int64)  # member-steps of each test's 2D runs
    for k in range(max_stages):
        todo = np.flatnonzero(~done)
        if not todo.size:
            break
        sub = [profiles[i] for i in todo]
        wd = None if workdir is None else os.path.join(workdir, f"stage_{k + 1}")
        stage = run_ensemble(_specs(sub, rd[todo]), settings,
                             sphere_diameter=sub[0].sphere_diameter, workdir=wd, log=log,
                             label=f"stage {k + 1}", tangent=gradient,
                             tangent_options=tangent_options)
        wall_2d += stage.wall
        cpu_2d += stage.cpu
        for j, i in enumerate(todo):
            p = profiles[i]
            m, u2, summ = _stage_metrics(stage, j, p, weights)
            sim[i] += settings.duration * settings.members
            if getattr(stage, "steps", None) is not None:
                steps[i] += int(np.sum(stage.steps[j]))
            for mm, st in enumerate(summ["status"]):
                if not st.startswith("ok"):
                    say(f"stage {k + 1}: {p.test_id} member {mm + 1} excluded: {st}")
            if summ["members_ok"] == 0:
                done[i] = True
                answer[i] = (rd[i], m, u2, summ, stage, j,
                             f"every member failed at stage {k + 1}: {summ['status']}",
                             (np.nan, np.nan), float(rd[i]))
                continue
            if gradient:
                r_next, r_members, jacobian[i] = newton_minima(stage, j, p, loss, rd[i])
                hist[i]["dU_dRd"].append(jacobian[i]["dU_dRd"])
            else:
                r_next, r_members = _corrected_step(column, corr[i], stage, j, p, loss, rd[i],
                                                    weights, m, u2)
            lo, hi = float(min(r_members)), float(max(r_members))
            h = hist[i]
            for key, v in (("rd", float(rd[i])), ("objective", m["objective"]),
                           ("U_model", summ["U"]), ("U_spread", summ["U_spread"]),
                           ("predicted", r_next), ("lo", lo), ("hi", hi),
                           ("members_ok", summ["members_ok"])):
                h[key].append(v)
            what = ("the 2D runs' Newton step" if gradient else "the corrected column's minimum")
            say(f"stage {k + 1}: {p.test_id} R_d = {1e3 * rd[i]:.3f} mm: 2D U = {summ['U']:.4f}"
                f" +- {summ['U_spread']:.4f} m/s (data {p.bulk_velocity:.4f}), MAE"
                f" {m['mae_u']:.4f} m/s" + (f", dU/dR_d = {jacobian[i]['dU_dRd']:.3f} 1/s"
                                            if gradient else "")
                + f"; {what} at {1e3 * r_next:.3f} mm"
                f" (members {1e3 * lo:.3f} .. {1e3 * hi:.3f})")
            move = abs(r_next - rd[i])
            inside = lo - 1e-12 <= rd[i] <= hi + 1e-12
            if move <= rd_tol * rd[i] or inside or k == max_stages - 1:
                done[i] = True
                why = ("the members' own minima bracket the R_d run" if inside else
                       f"it moved by {100 * move / rd[i]:.2f} % <= {100 * rd_tol:g} %"
                       if move <= rd_tol * rd[i] else
                       f"stopped after max_stages = {max_stages}, still moving by"
                       f" {100 * move / rd[i]:.2f} %")
                lead = (f"gradient method, {k + 1} 2D stage(s) with forward-mode tangents: R_d"
                        " is the Newton step from the last 2D run" if gradient else
                        f"multi-fidelity search, {k + 1} 2D stage(s): R_d is the corrected"
                        " column's minimum next to the last 2D run")
                answer[i] = (r_next, m, u2, summ, stage, j,
                             f"{lead} (at {1e3 * rd[i]:.3f} mm, whose profile and metrics are"
                             f" reported); {why}", (lo, hi), float(rd[i]))
            else:
                rd[i] = r_next
        if workdir is not None:
            _write_record(workdir, profiles, hist)
    seconds = (time.perf_counter() - t0) / nt
    out = []
    for i, p in enumerate(profiles):
        r, m, u2, summ, stage, j, note, (lo, hi), r_run = answer[i]
        extra = {"R_d_lo": lo, "R_d_hi": hi, "R_d_run": r_run,
                 "U_spread": summ["U_spread"], **_run_extra(summ),
                 "members": summ["members_ok"], "sim_time": float(sim[i]),
                 "member_steps": int(steps[i]),
                 "stages": len(hist[i]["rd"]), "cpu_2d": cpu_2d, "wall_2d": wall_2d}
        if gradient and jacobian[i] is not None:
            jac = jacobian[i]
            extra.update({"dU_dRd": jac["dU_dRd"], "R_d_data_lo": jac["R_d_data_lo"],
                          "R_d_data_hi": jac["R_d_data_hi"], "data_sigma": jac["data_sigma"],
                          "data_sigma_is": jac["data_sigma_is"]})
        out.append(fit.Calibration(profile=p, rd=float(r), model="sph", method=method,
                                   loss=loss, metrics=m, u_model=u2, seconds=seconds,
                                   ok=summ["members_ok"] > 0, note=note,
                                   history={k: np.asarray(v) for k, v in hist[i].items()},
                                   extra=extra, profile_2d=stage.profile(j)))
    return out


def _corrected_step(column, corr: Corrected, stage, j, p, loss, r, weights, m, u2):
    """The multi-fidelity step of one test (module docstring, steps 2 and 3): the correction
    measured at R_k = r is added to `corr`, and the corrected column's minimum is taken from the
    members' mean and from each good member (and, for a member stopped before its asymptote,
    the member moved by the asymptote's uncertainty either way: the interval includes it).
    Returns (R_next, [R_next of each member variant])."""
    n = len(p.z)
    t1 = make_targets([p])
    evc = column.evaluate(np.array([r]), t1, weights)
    uc, Uc = evc.u_model[0, :n], float(evc.metrics["U_model"][0])
    corr.rd.append(float(r))
    corr.du.append(u2 - uc)
    corr.dbulk.append(m["U_model"] - Uc)
    members = stage.member_u_at(j, p.z)
    member_bulk = np.asarray(t1.comparable_bulk(jnp.asarray(stage.bulk[j]),
                                                jnp.asarray(members)))
    err = getattr(stage, "asymptote_err", None)
    err = np.zeros(stage.bulk.shape[1]) if err is None else np.nan_to_num(err[j])
    per_member = [Corrected(corr.rd[:-1] + [float(r)],
                            corr.du[:-1] + [(1 + sg * err[mm]) * members[mm] - uc],
                            corr.dbulk[:-1] + [(1 + sg * err[mm]) * float(member_bulk[mm]) - Uc])
                  for mm in np.flatnonzero(stage.ok[j])
                  for sg in ((0.0, 1.0, -1.0) if err[mm] > 0 else (0.0,))]
    r_next, *r_members = corrected_minima(column, p, [corr, *per_member], loss, r)
    return r_next, r_members


def _run_extra(summ) -> dict:
    """calibration.csv's columns of how the reported 2D run was made: its c_0 [m/s], the
    asymptote's relative correction of U and that correction's uncertainty."""
    return {k: summ.get(k, np.nan) for k in ("sound_speed", "asymptote", "asymptote_err")}


def _write_record(workdir, profiles, hist):
    rec = {p.test_id: {k: [float(x) for x in v] for k, v in h.items()}
           for p, h in zip(profiles, hist, strict=True)}
    with open(os.path.join(workdir, "search.json"), "w") as f:
        json.dump(rec, f, indent=1)


def sweep2d(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *, loss: str | None = None,
            factors=(0.6, 0.8, 1.0, 1.25, 1.5), workdir: str | None = None, log=print,
            rd0=None):
    """The plain 2D sweep: the ensemble at R = factor x R_0 for every factor (one stage of tests x
    factors), answer the parabola vertex through the best point and its neighbours (or the best
    point). Returns `fit.Calibration`s (method "sweep") with the same extra fields as `search`."""
    settings.check()
    column = low_fidelity(settings, profiles)
    column.check(profiles)
    loss = loss or losses.default_loss(profiles)
    weights = losses.loss_weights(loss)
    t0 = time.perf_counter()
    rd = (np.array([c.rd for c in fit.sweep(column, profiles, loss=loss)]) if rd0 is None
          else np.asarray(rd0, float))
    f = np.asarray(factors, float)
    rep = [p for p in profiles for _ in f]
    rds = np.concatenate([np.minimum(r * f, rd_upper(p)) for p, r in zip(profiles, rd,
                                                                           strict=True)])
    stage = run_ensemble(_specs(rep, rds), settings, sphere_diameter=profiles[0].sphere_diameter,
                         workdir=None if workdir is None else os.path.join(workdir, "sweep"),
                         log=log, label="sweep")
    out = []
    for i, p in enumerate(profiles):
        rows = range(i * len(f), (i + 1) * len(f))
        res = [_stage_metrics(stage, j, p, weights) for j in rows]
        obj = np.array([r[0]["objective"] for r in res])
        x = rds[list(rows)]
        b = int(np.nanargmin(obj))
        r_best, vertex = fit.refined_minimum(x, obj, v_shaped=loss == "bulk")
        note = ("parabola vertex of the 2D sweep (not itself run)" if vertex else
                "best point of the 2D sweep")
        m, u2, summ = res[b]
        extra = {"R_d_lo": np.nan, "R_d_hi": np.nan, "U_spread": summ["U_spread"],
                 **_run_extra(summ),
                 "members": summ["members_ok"], "sim_time": settings.duration
                 * settings.members * len(f), "stages": 1, "cpu_2d": stage.cpu,
                 "wall_2d": stage.wall}
        out.append(fit.Calibration(
            profile=p, rd=r_best, model="sph", method="sweep", loss=loss, metrics=m,
            u_model=u2, seconds=(time.perf_counter() - t0) / len(profiles),
            ok=summ["members_ok"] > 0, note=note,
            history={"rd": x, "objective": obj,
                     "U_model": np.array([r[2]["U"] for r in res])},
            extra=extra, profile_2d=stage.profile(rows[b])))
    return out
