"""Calibrating R_d with the 2D particle solver: one path (`calibrate`) for its three methods.

    results = calibrate(profiles, EnsembleSettings(dp=0.004), workdir="out")  # a few 2D stages
    results = calibrate(profiles, EnsembleSettings(dp=0.004), method="gradient")
    results = sweep2d(profiles, EnsembleSettings(dp=0.004), factors=(0.6, 0.8, 1, 1.25, 1.5))

**One path.** Every method shares `calibrate`: the targets (the profiles with their datum and
loss), the start (the column's own calibration), the stages of 2D runs (one ensemble a stage
over every test still open, with tangents where the method needs them), the evaluation of each
run against its target (`stage_metrics`: the same metrics for every method), the stopping rule,
the history and the record. A method (`methods2d`) only says which runs a test needs first and
what its runs make of the next R.

A profile's trip goes down the layers: this loop, its method (`methods2d`, with `corrected` or
`newton`), the stage's runs (`ensemble`), the particle solver (`jaxsph`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from calibration import fit, losses
from calibration.corrected import low_fidelity
from calibration.ensemble import DEFAULT_SETTINGS, EnsembleResult, EnsembleSettings, run_ensemble
from calibration.methods2d import Step, Sweep, method_named
from calibration.models import comparable_bulk, make_targets, scored
from jaxsph import distributed
from jaxsph.runner import ChannelSpec

# the history's per-run and per-stage records, in this order (then a method's own records)
RUN_KEYS = ("rd", "objective", "U_model", "U_spread", "members_ok", "stage")
STEP_KEYS = ("predicted", "lo", "hi")
# the gradient method's Jacobian record that calibration.csv reports
JACOBIAN_KEYS = ("dU_dRd", "R_d_data_lo", "R_d_data_hi", "data_sigma", "data_sigma_is")


class Point(NamedTuple):
    """One 2D run of a stage against its test's target (`stage_metrics`)."""

    metrics: dict  # the loss terms, U_model and the objective
    u: np.ndarray  # [M] the good members' mean velocity at the reference's elevations [m/s]
    summary: dict  # `EnsembleResult.summary` of the run


class Answer(NamedTuple):
    """Where a test stopped: its R_d and the run reported with it."""

    rd: float  # the method's answer [m]
    point: Point  # the reported run against the target
    stage: EnsembleResult  # the stage that holds the reported run
    row: int  # the reported run's channel in that stage
    note: str  # how the answer was found and why the test stopped
    lo: float  # the members' interval on the answer [m] (NaN where the method has none)
    hi: float
    rd_run: float  # R_d of the reported run [m]


@dataclasses.dataclass
class History:
    """One test's record over the stages: every run's R, metrics and stage (RUN_KEYS), every
    stage's predicted next R and interval (STEP_KEYS), and a method's own per-stage scalars."""

    lists: dict = dataclasses.field(
        default_factory=lambda: {k: [] for k in RUN_KEYS + STEP_KEYS})

    def add_run(self, r: float, point: Point, stage: int):
        m, summ = point.metrics, point.summary
        for key, v in zip(RUN_KEYS, (float(r), m["objective"], summ["U"], summ["U_spread"],
                                     summ["members_ok"], stage), strict=True):
            self.lists[key].append(v)

    def add_step(self, st: Step):
        for key, v in (("predicted", st.r_next), ("lo", st.lo), ("hi", st.hi),
                       *st.record.items()):
            if np.ndim(v) == 0 and not isinstance(v, str):
                self.lists.setdefault(key, []).append(float(v))

    @property
    def stages(self) -> int:
        return int(max(self.lists["stage"]))

    def arrays(self) -> dict:
        return {k: np.asarray(v) for k, v in self.lists.items()}


def specs_at(profiles, rd) -> list:
    """The 2D channels of `profiles` at R_d = rd [m] (one each)."""
    return [ChannelSpec(depth=p.depth, slope=p.slope, rd=float(r), test_id=p.test_id,
                        bulk_velocity=p.bulk_velocity, datum=p.datum.reference,
                        datum_offset=p.datum.offset) for p, r in zip(profiles, rd, strict=True)]


def stage_metrics(stage, i, profile, weights) -> Point:
    """The 2D stage's run i against its test's reference (member mean): the loss terms, U_model
    (the members' mean U over H above the datum, or for a profile's mean the same quadrature of
    the members' mean profile) and its spread."""
    z = np.asarray(profile.z, float)
    u2 = stage.u_at(i, z)
    t = make_targets([profile])
    summ = stage.summary(i)
    bulk = comparable_bulk(t, jnp.asarray([summ["U"]]), jnp.asarray(u2[None]))
    m, objective = scored(t, jnp.asarray(u2[None]), bulk, jnp.asarray(weights))
    m = {k: float(np.asarray(v)[0]) for k, v in m.items()}
    m["objective"] = float(np.asarray(objective)[0])
    return Point(m, u2, summ)


def calibrate(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *, method="multifidelity",
              loss: str | None = None, max_stages: int = 4, rd_tol: float = 0.02,
              workdir: str | None = None, log=print, rd0=None, tangent_options: dict | None = None,
              factors=None):
    """Calibrates every profile with the 2D solver: the one path of every 2D method.

    The targets are the profiles (with their datum and loss); each stage builds the 2D runs that
    the tests still need (one per test, or a sweep's several), runs them as one ensemble
    (`run_ensemble`, with forward-mode tangents where the method needs them), evaluates every
    run against its target (`stage_metrics`), hands each test's runs to its method for the next
    R (`methods2d.Step`), and stops a test when the method says so or when the next R moves by
    at most rd_tol R or lies inside the members' interval. The record (`fit.Calibration`, its
    history, OUT/search.json) is the same for every method.

    Returns a list of `fit.Calibration` (method: "multifidelity", "gradient" or "sweep") whose
    `extra` holds R_d_lo, R_d_hi, R_d_run, U_spread, members, sim_time, member_steps and stages
    (and, for the gradient method, dU_dRd and the data's interval), and whose history holds
    every run's R, metrics and stage, and every stage's predicted next R and interval.

    Args:
      profiles: `calibration.data.Profile` list (their sphere diameters must agree).
      settings: the 2D runs (EnsembleSettings).
      method: "multifidelity" (the next R from the corrected column), "gradient" (from the 2D
        runs' own derivative) or "sweep" (one stage at factors x R_0), or an object with the
        methods' interface (a `methods2d.Method`: `CorrectedColumn`, `Newton`, `Sweep`).
      loss: "mae" or "bulk" (losses.loss_weights); None: `losses.default_loss`.
      max_stages: 2D stages at most per test.
      rd_tol: a test stops when the next R would move by less than rd_tol R (or lies inside
        the ensemble's interval).
      workdir: folder for the checkpoints and stage records (None: none); a rerun with the same
        folder and inputs resumes (finished stages are read back, not rerun).
      log: progress lines (None: silent).
      rd0: start values [m] per profile (default: the column's own calibration).
      tangent_options: the tangent runs' options (`ensemble.run_ensemble`; method gradient).
      factors: the sweep's multiples of R_0 (method sweep).
    """
    meth = method_named(method, tangent_options, factors)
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
        rd0 = [c.rd for c in fit.sweep(column, profiles, loss=loss)]
        say("start: the mirrored lattice column's own calibration, R_d = "
            + ", ".join(f"{p.test_id} {1e3 * r:.2f} mm" for p, r in zip(profiles, rd0,
                                                                        strict=True)))
    nt = len(profiles)
    pending = meth.start(profiles, np.asarray(rd0, float), column, loss)
    hist = [History() for _ in range(nt)]
    record = [{} for _ in range(nt)]
    answer: list[Answer | None] = [None] * nt
    cost = {"wall_2d": 0.0, "cpu_2d": 0.0}
    sim = np.zeros(nt)
    steps = np.zeros(nt, np.int64)  # member-steps of each test's 2D runs
    for k in range(max_stages):
        todo = [i for i in range(nt) if answer[i] is None]
        if not todo:
            break
        pairs = [(i, r) for i in todo for r in pending[i]]
        label = meth.label(k)
        wd = None if workdir is None else os.path.join(workdir, label.replace(" ", "_"))
        stage = run_ensemble(specs_at([profiles[i] for i, _ in pairs], [r for _, r in pairs]),
                             settings, sphere_diameter=profiles[todo[0]].sphere_diameter,
                             workdir=wd, log=log, label=label, tangent=meth.tangent,
                             tangent_options=meth.tangent_options)
        cost["wall_2d"] += stage.wall
        cost["cpu_2d"] += stage.cpu
        for i in todo:
            p = profiles[i]
            rows = [j for j, (ii, _) in enumerate(pairs) if ii == i]
            rd = np.array([pairs[j][1] for j in rows])
            points = [stage_metrics(stage, j, p, weights) for j in rows]
            sim[i] += settings.duration * settings.members * len(rows)
            if getattr(stage, "steps", None) is not None:
                steps[i] += int(sum(np.sum(stage.steps[j]) for j in rows))
            for r, pt in zip(rd, points, strict=True):
                hist[i].add_run(r, pt, k + 1)
                for mm, st in enumerate(pt.summary["status"]):
                    if not st.startswith("ok"):
                        say(f"stage {k + 1}: {p.test_id} at R_d = {1e3 * r:.3f} mm member"
                            f" {mm + 1} excluded: {st}")
            if all(pt.summary["members_ok"] == 0 for pt in points):
                answer[i] = Answer(float(rd[0]), points[0], stage, rows[0],
                                   f"every member failed at stage {k + 1}:"
                                   f" {points[0].summary['status']}", np.nan, np.nan,
                                   float(rd[0]))
                continue
            st = meth.step(i, p, stage, rows, points, rd)
            hist[i].add_step(st)
            record[i] = st.record
            answer[i] = _stop_or_go(meth, st, k, p, stage, rows, points, rd, rd_tol, max_stages,
                                    say)
            if answer[i] is None:
                pending[i] = [st.r_next]
        if workdir is not None:
            _write_record(workdir, profiles, hist)
    seconds = (time.perf_counter() - t0) / nt
    return [_calibration(p, answer[i], hist[i], record[i], meth.name, loss, seconds,
                         sim_time=float(sim[i]), member_steps=int(steps[i]), **cost)
            for i, p in enumerate(profiles)]


def _stop_or_go(meth, st: Step, k, p, stage, rows, points, rd, rd_tol, max_stages, say):
    """The shared stopping rule for one test after stage k: its Answer, or None to run again at
    st.r_next."""
    r_run = float(rd[st.row])
    pt = points[st.row]
    m, summ = pt.metrics, pt.summary
    say(f"stage {k + 1}: {p.test_id} R_d = {1e3 * r_run:.3f} mm: 2D U = {summ['U']:.4f}"
        f" +- {summ['U_spread']:.4f} m/s (data {p.bulk_velocity:.4f}), MAE"
        f" {m['mae_u']:.4f} m/s" + (f", dU/dR_d = {st.record['dU_dRd']:.3f} 1/s"
                                    if "dU_dRd" in st.record else "")
        + f"; {meth.what} at {1e3 * st.r_next:.3f} mm"
        + (f" (members {1e3 * st.lo:.3f} .. {1e3 * st.hi:.3f})" if np.isfinite(st.lo) else ""))
    move = abs(st.r_next - r_run)
    inside = st.lo - 1e-12 <= r_run <= st.hi + 1e-12
    if not (st.final or move <= rd_tol * r_run or inside or k == max_stages - 1):
        return None
    why = (st.final if st.final else
           "the members' own minima bracket the R_d run" if inside else
           f"it moved by {100 * move / r_run:.2f} % <= {100 * rd_tol:g} %"
           if move <= rd_tol * r_run else
           f"stopped after max_stages = {max_stages}, still moving by"
           f" {100 * move / r_run:.2f} %")
    lead = meth.lead.format(k=k + 1, n=len(rows))
    return Answer(st.r_next, pt, stage, rows[st.row],
                  f"{lead} (reported: the run at {1e3 * r_run:.3f} mm, its profile and"
                  f" metrics); {why}", st.lo, st.hi, r_run)


def _calibration(p, a: Answer, hist: History, record: dict, method: str, loss: str,
                 seconds: float, **cost) -> fit.Calibration:
    """A test's `fit.Calibration` from its Answer, history and its method's last record."""
    summ = a.point.summary
    extra = {"R_d_lo": a.lo, "R_d_hi": a.hi, "R_d_run": a.rd_run, "U_spread": summ["U_spread"],
             **_run_extra(summ), "members": summ["members_ok"], "sim_time": cost["sim_time"],
             "member_steps": cost["member_steps"], "stages": hist.stages,
             "cpu_2d": cost["cpu_2d"], "wall_2d": cost["wall_2d"]}
    extra.update({key: record[key] for key in JACOBIAN_KEYS if key in record})
    return fit.Calibration(profile=p, rd=float(a.rd), model="sph", method=method, loss=loss,
                           metrics=a.point.metrics, u_model=a.point.u, seconds=seconds,
                           ok=summ["members_ok"] > 0, note=a.note, history=hist.arrays(),
                           extra=extra, profile_2d=a.stage.profile(a.row))


def search(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *, method="multifidelity",
           **kw):
    """The multi-fidelity search (method "multifidelity") or the gradient method ("gradient"):
    `calibrate` with that method (its arguments)."""
    if method == "sweep":
        raise ValueError("search() runs method multifidelity or gradient; the sweep is sweep2d()")
    return calibrate(profiles, settings, method=method, **kw)


def sweep2d(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *,
            factors=(0.6, 0.8, 1.0, 1.25, 1.5), **kw):
    """The plain 2D sweep (`methods2d.Sweep`): `calibrate` with method "sweep" at R = factors x
    R_0."""
    return calibrate(profiles, settings, method=Sweep(factors), **kw)


def _run_extra(summ) -> dict:
    """calibration.csv's columns of how the reported 2D run was made: its c_0 [m/s], the
    asymptote's relative correction of U and that correction's uncertainty."""
    return {k: summ.get(k, np.nan) for k in ("sound_speed", "asymptote", "asymptote_err")}


def _write_record(workdir, profiles, hist):
    if not distributed.is_main():  # (written once: by process 0 of a multi-process run)
        return
    rec = {p.test_id: {k: [float(x) for x in v] for k, v in h.lists.items()}
           for p, h in zip(profiles, hist, strict=True)}
    with open(os.path.join(workdir, "search.json"), "w") as f:
        json.dump(rec, f, indent=1)
