"""The multi-fidelity method's model: the lattice column corrected by the 2D runs, and its minimum.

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
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from calibration import fit, losses
from calibration.ensemble import EnsembleSettings
from calibration.models import (
    ColumnModel,
    comparable_bulk,
    make_targets,
    max_model_depth,
    rd_upper,
    scored,
)
from jaxsph.columns import ColumnConfig
from jaxsph.runner import column_depth_bucket

GRID = 97  # R values of the dense column grid of step 3


def low_fidelity(settings: EnsembleSettings, profiles) -> ColumnModel:
    """The 2D scheme's 1D reduction at the settings' d_p (the cheap model of the search)."""
    depth_max = column_depth_bucket(max_model_depth(profiles))
    cfg = ColumnConfig(model="lattice", dp=settings.dp, turbulence=settings.turbulence,
                       max_depth=depth_max,
                       scheme="consistent" if settings.scheme == "consistent" else "k17",
                       **settings.near_bed())
    return ColumnModel(cfg=cfg, bucket=GRID, sweep_points=12)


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
        _, objective = scored(t, jnp.asarray(u), jnp.asarray(ev.metrics["U_model"] + db),
                              jnp.asarray(weights))
        obj = np.where(ev.ok, np.asarray(objective, float), np.inf)
        out.append(fit.refined_minimum(grid, obj, v_shaped=loss == "bulk")[0])
    return out


def corrected_step(column, corr: Corrected, stage, j, p, loss, r, weights, m, u2):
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
    member_bulk = np.asarray(comparable_bulk(t1, jnp.asarray(stage.bulk[j]),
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
