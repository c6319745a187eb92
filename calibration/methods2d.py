"""The three 2D methods, each a `Method` that `calibrate2d.calibrate` runs through one loop: which
runs a test needs first (`start`) and what a stage's runs make of its next R (`step`, a `Step`).

    CorrectedColumn  "multifidelity": the lattice column corrected by the 2D runs (`corrected`)
    Newton           "gradient": Newton in ln R_d on the runs' own tangents (`newton`)
    Sweep            "sweep": one stage at fixed multiples of R_0, the parabola's vertex

**The sweep** (`method="sweep"`) runs the 2D ensemble at fixed multiples of the column's R_0
(one stage of tests x R values) and takes the vertex of the parabola through the best point and
its neighbours; it is the plain method the search is compared with (`benchmarks/calibrate_2d.py`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calibration import fit, losses
from calibration.corrected import Corrected, corrected_step
from calibration.models import rd_upper
from calibration.newton import GRADIENT_TANGENT, newton_minima

METHODS = ("multifidelity", "gradient", "sweep")


@dataclasses.dataclass
class Step:
    """What a 2D method makes of one test's runs at a stage (`calibrate2d.calibrate`).

    r_next: the method's next R (its answer if the test stops here) [m].
    lo, hi: the members' interval on it (NaN where the method has none).
    row: which of the test's runs at this stage is the one reported (its profile and metrics).
    final: the method's own reason to stop here (None: the shared stopping rule decides).
    record: further per-stage values for the history and calibration.csv (the gradient
      method's Jacobian and data interval).
    """

    r_next: float
    lo: float = np.nan
    hi: float = np.nan
    row: int = 0
    final: str | None = None
    record: dict = dataclasses.field(default_factory=dict)


class Method:
    """What every 2D method shares (`calibrate2d.calibrate`): no tangents, one run per test and
    stage from R_0, stages named by their number."""

    tangent, tangent_options = False, None

    def start(self, profiles, rd0, column, loss):
        """The runs each test needs first: [[R, ...] per test]."""
        self.column, self.loss = column, loss
        return [[float(r)] for r in rd0]

    def label(self, k: int) -> str:
        """The name of stage k (0-based): its log label and its checkpoint folder."""
        return f"stage {k + 1}"


class CorrectedColumn(Method):
    """The multi-fidelity step (module docstring): one 2D run per test and stage, the next R the
    minimum of the column corrected by the 2D runs so far."""

    name = "multifidelity"
    lead = "multi-fidelity search, {k} 2D stage(s): R_d is the corrected column's minimum"
    what = "the corrected column's minimum"

    def start(self, profiles, rd0, column, loss):
        self.corr = [Corrected([], [], []) for _ in profiles]
        return super().start(profiles, rd0, column, loss)

    def step(self, i, p, stage, rows, points, rd):
        pt, r = points[0], rd[0]
        r_next, r_members = corrected_step(self.column, self.corr[i], stage, rows[0], p,
                                           self.loss, r, losses.loss_weights(self.loss),
                                           pt.metrics, pt.u)
        return Step(r_next, float(min(r_members)), float(max(r_members)))


class Newton(Method):
    """The gradient method's step (module docstring): one 2D run with tangents per test and
    stage, the next R the Newton step on the 2D flow itself (`newton_minima`)."""

    name, tangent = "gradient", True
    lead = ("gradient method, {k} 2D stage(s) with forward-mode tangents: R_d is the Newton"
            " step from the last 2D run")
    what = "the 2D runs' Newton step"

    def __init__(self, tangent_options: dict | None = None):
        self.tangent_options = GRADIENT_TANGENT if tangent_options is None else tangent_options

    def step(self, i, p, stage, rows, points, rd):
        r_next, r_members, jac = newton_minima(stage, rows[0], p, self.loss, rd[0])
        return Step(r_next, float(min(r_members)), float(max(r_members)), record=jac)


class Sweep(Method):
    """The plain 2D sweep: one stage of runs at fixed multiples of the column's R_0 per test,
    the answer the parabola vertex (the V's apex for the bulk loss) through the best run and its
    neighbours, or the best run; the run reported is the best one. No members' interval."""

    name = "sweep"
    lead = "plain 2D sweep over {n} values of R_d"
    what = "the sweep's minimum"

    def __init__(self, factors=(0.6, 0.8, 1.0, 1.25, 1.5)):
        self.factors = np.sort(np.asarray(factors, float))

    def start(self, profiles, rd0, column, loss):
        super().start(profiles, rd0, column, loss)
        return [list(np.minimum(r * self.factors, rd_upper(p)))
                for p, r in zip(profiles, rd0, strict=True)]

    def label(self, k: int) -> str:
        return "sweep"

    def step(self, i, p, stage, rows, points, rd):
        obj = np.array([pt.metrics["objective"] if pt.summary["members_ok"] else np.nan
                        for pt in points])
        b = int(np.nanargmin(obj))
        r_best, vertex = fit.refined_minimum(rd, obj, v_shaped=self.loss == "bulk")
        return Step(float(r_best), row=b,
                    final=("the parabola vertex through the best run and its neighbours (not"
                           " itself run)" if vertex else "the best run of the sweep"))


def method_named(method, tangent_options=None, factors=None):
    if not isinstance(method, str):
        return method
    if method not in METHODS:
        raise ValueError(f"unknown 2D method {method!r}; expected one of {', '.join(METHODS)}")
    if method == "gradient":
        return Newton(tangent_options)
    if method == "sweep":
        return Sweep() if factors is None else Sweep(factors)
    return CorrectedColumn()
