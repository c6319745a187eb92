"""Each flow's bulk velocity as a function of R_d, U_i(R_d), with its exact derivative: what a
roughness law across tests is fitted through (`calibration.laws`).

A law sets R_d = R(theta; H, S0, d_s), and a test's predicted U is the model's U at that R_d.
The model's U depends on R_d alone for a given flow, so each test's U_i(R_d) is one smooth
function of one variable. It is tabulated once per test (`column_curves`: the column model's U
and its implicit dU/dR_d at `GRID` points of ln R_d over (R_MIN, d_s]) and interpolated by the
cubic Hermite spline through those values and slopes in (ln R_d, ln U) (scipy's
CubicHermiteSpline), so that a law's fits, its leave-one-out folds and its nested selection
cost no model evaluation each. `Curves.check` measures the interpolant against the model at
the R_d a fit lands on (its error is reported with every law).

At the 2D level (`corrected_curves`), the multi-fidelity correction of a 2D calibration's
record: U_2D,i(R) = U_col,i(R) c_i (R / R_i)^e_i, with c_i and e_i such that value and slope
d ln U / d ln R_d equal the 2D runs' own at their calibrated R_i (the recorded U and dU/dR_d of
`jaxsph calibrate --model sph --method gradient`): first order in ln R_d about each test's 2D
answer, the column's curvature beyond it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.interpolate import CubicHermiteSpline

R_MIN = 1e-3  # the smallest R_d tabulated [m]
GRID = 41  # points of ln R_d per test (the spline then within about 1e-4 of U between them)


@dataclasses.dataclass(frozen=True)
class Flow:
    """The flows a law is fitted to or predicts (host numpy, one entry per flow).

    Attributes:
      test_id, role: names ("-" role for a new flow).
      depth: H above the datum [m]; slope: S0 [-]; sphere_diameter: d_s [m].
      u_data: the measured bulk velocity U [m/s] (nan for a flow not measured).
    """

    test_id: tuple[str, ...]
    role: tuple[str, ...]
    depth: np.ndarray
    slope: np.ndarray
    sphere_diameter: np.ndarray
    u_data: np.ndarray

    @classmethod
    def of(cls, profiles) -> Flow:
        return cls(test_id=tuple(p.test_id for p in profiles),
                   role=tuple(p.role for p in profiles),
                   depth=np.array([p.depth for p in profiles], float),
                   slope=np.array([p.slope for p in profiles], float),
                   sphere_diameter=np.array([p.sphere_diameter for p in profiles], float),
                   u_data=np.array([p.bulk_velocity if p.measured_bulk else np.nan
                                    for p in profiles], float))

    def take(self, index) -> Flow:
        index = np.asarray(index, int)
        return Flow(test_id=tuple(self.test_id[i] for i in index),
                    role=tuple(self.role[i] for i in index), depth=self.depth[index],
                    slope=self.slope[index], sphere_diameter=self.sphere_diameter[index],
                    u_data=self.u_data[index])

    def __len__(self) -> int:
        return len(self.test_id)


@dataclasses.dataclass(frozen=True)
class Curves:
    """U_i(R_d) of each flow (module docstring): splines in (ln R_d, ln U) per flow.

    Attributes:
      flows: the flows, in order.
      splines: one CubicHermiteSpline per flow.
      table: the tabulated (R_d, U, dU/dR_d) [T, K] the splines pass through.
      source: what the curves were made from, for outputs.
    """

    flows: Flow
    splines: tuple
    table: tuple
    source: str

    @property
    def r_max(self) -> np.ndarray:
        """The largest R_d tabulated per flow (its d_s) [m]."""
        return self.table[0].max(1)

    def u(self, rd, index=None):
        """U and dU/dR_d at R_d = rd [n] of the flows `index` [n] (default: all, in order)."""
        index = np.arange(len(self.flows)) if index is None else np.asarray(index, int)
        rd = np.clip(np.asarray(rd, float), R_MIN, self.r_max[index])
        x = np.log(rd)
        lu = np.array([self.splines[i](xi) for i, xi in zip(index, x, strict=True)])
        slope = np.array([self.splines[i](xi, 1) for i, xi in zip(index, x, strict=True)])
        u = np.exp(lu)
        return u, u * slope / rd

    def calibrated(self) -> np.ndarray:
        """Each flow's own R_d: the root of U_i(R_d) = U_data,i on the curve [m] (nan where U_data
        lies outside the tabulated range)."""
        out = np.full(len(self.flows), np.nan)
        for i, s in enumerate(self.splines):
            target = np.log(self.flows.u_data[i])
            roots = s.solve(target, extrapolate=False)
            roots = roots[np.isfinite(roots)]
            if roots.size:
                out[i] = float(np.exp(roots[0]))
        return out

    def take(self, index) -> Curves:
        index = np.asarray(index, int)
        return Curves(flows=self.flows.take(index),
                      splines=tuple(self.splines[i] for i in index),
                      table=tuple(a[index] for a in self.table), source=self.source)


def grid(sphere_diameter: float, n: int = GRID) -> np.ndarray:
    """The tabulated R_d: n points evenly spaced in ln R_d over [R_MIN, d_s] [m]."""
    return np.exp(np.linspace(np.log(R_MIN), np.log(sphere_diameter), n))


def bulk_curves(model, profiles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's U and dU/dR_d over `grid` for each profile: (rd, U, dU/dR_d) [T, GRID]."""
    rd = np.stack([grid(p.sphere_diameter) for p in profiles])
    return bulk_curves_at(model, profiles, rd)


def bulk_curves_at(model, profiles, rd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's U and dU/dR_d at R_d = rd [T] or [T, K] of each profile's flow.

    One batched evaluation of the model with the bulk loss against U = 0, so that the objective
    is U itself (the mean over H above the datum) and its gradient the exact dU/dR_d."""
    from calibration import losses
    from calibration.models import make_targets

    rd = np.asarray(rd, float)
    rd2 = rd.reshape(len(profiles), -1)
    zero = [dataclasses.replace(p, bulk_velocity=0.0, measured_bulk=True) for p in profiles]
    targets = make_targets(zero, repeats=rd2.shape[1])
    ev = model.evaluate(rd2.ravel(), targets, losses.loss_weights("bulk"), gradient=True)
    if not np.all(ev.ok):
        bad = sorted({profiles[i // rd2.shape[1]].test_id for i in np.flatnonzero(~ev.ok)})
        raise RuntimeError(f"the {model.name} model failed for {', '.join(bad)} at R_d ="
                           f" {np.unique(rd2[~ev.ok.reshape(rd2.shape)])} m")
    return rd, ev.objective.reshape(rd.shape), ev.grad.reshape(rd.shape)


def from_table(flows: Flow, rd, u, dudr, source: str) -> Curves:
    """Curves through tabulated (R_d, U, dU/dR_d) [T, K] per flow."""
    rd, u, dudr = (np.asarray(a, float) for a in (rd, u, dudr))
    splines = tuple(CubicHermiteSpline(np.log(r), np.log(v), r * d / v)
                    for r, v, d in zip(rd, u, dudr, strict=True))
    return Curves(flows=flows, splines=splines, table=(rd, u, dudr), source=source)


def column_curves(model, profiles) -> Curves:
    """U_i(R_d) of a column model (module docstring)."""
    rd, u, dudr = bulk_curves(model, profiles)
    return from_table(Flow.of(profiles), rd, u, dudr,
                      source=f"{model.name} column, d_p = {model.cfg.dp} m")


def corrected_curves(column: Curves, rd_2d, u_2d, dudr_2d, source: str) -> Curves:
    """The 2D level's U_i(R_d): the column's curves corrected to the 2D runs' value and slope at
    each test's 2D R_d (module docstring). rd_2d, u_2d, dudr_2d [T] from a 2D calibration."""
    rd_2d, u_2d, dudr_2d = (np.asarray(a, float) for a in (rd_2d, u_2d, dudr_2d))
    u_c, du_c = column.u(rd_2d)
    c = u_2d / u_c
    e = rd_2d * dudr_2d / u_2d - rd_2d * du_c / u_c
    rd, u, dudr = column.table
    # ln U_2D = ln U_col + ln c + e (ln R - ln R_i): U_2D = U_col c (R / R_i)^e
    factor = c[:, None] * (rd / rd_2d[:, None]) ** e[:, None]
    return from_table(column.flows, rd, u * factor, (dudr + e[:, None] * u / rd) * factor,
                      source=source)
