"""Roughness laws across tests, fitted in U, with predictive intervals (`jaxsph calibrate --law`).

A law gives R_d for a flow from its depth, slope and sphere size, R_d = R(theta; H, S0, d_s); a
test's predicted U is the model's U at that R_d (`calibration.curves`). The parameters theta are
fitted to the measured U of all the fitting tests at once, by least squares on the relative
errors r_i = U_i(R(theta; x_i)) / U_data,i - 1, with the exact Jacobian
dr_i/dtheta = dU_i/dR_d dR/dtheta / U_data,i (scipy's least_squares), not by regressing each
test's calibrated R_d afterwards.

The forms (declared before any was scored; `FORMS`):
- `constant`: one R_d for the bed, R_d = r.
- `depth`: R_d / H = a H^b (H in m), the reference study's law.
- `depth-slope`: R_d / H = a H^b S0^c.
- `submergence`: R_d / d_s = r_inf + (r_0 - r_inf) exp(-(H / d_s) / lambda), an R_d that levels
  off to a bed constant r_inf d_s in deep flow; r_inf, r_0 in (0, 1) (R_d within the sphere) and
  lambda > 0. On one bed, H / d_s is H rescaled: `depth` and a power law in H / d_s are the same
  law, and no form can tell d_s's own effect from H's.
No form uses Fr or Re: they contain U, the quantity predicted.

Baselines without SPH (`BASELINES`), fitted to U directly in the same way:
- `ferguson`: U / u* = a1 a2 (H / d_s) / sqrt(a1^2 + a2^2 (H / d_s)^(5/3)) (Ferguson 2007, the
  variable-power resistance equation; a1, a2 fitted).
- `log-law`: U / u* = (1 / kappa) (ln(H / k_s) - 1) + B_r, the depth mean of the rough-wall log
  law from the datum (kappa = 0.41, B_r = 8.5), k_s fitted.

Predictive interval of a flow the fit did not see (`Fit.predict`): with s^2 the residual
variance sum r_i^2 / (n - p) of the fit and g = dr/dtheta at the new flow, the relative error of
its predicted U has variance s^2 (1 + g^T (J^T J)^-1 g), and the interval at level L is
U_pred (1 +- t_(n-p)((1 + L) / 2) s sqrt(1 + g^T (J^T J)^-1 g)). The residual term dominates
here: the twelve tests scatter by about 10 % in U around any smooth law.

    fit = fit_law(FORMS["depth"], curves, index)      # index: the fitting tests
    pred = fit.predict(curves, others)                 # U, R_d, and the 68 % and 90 % intervals
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from calibration.curves import R_MIN, Curves, Flow

KAPPA, B_R = 0.41, 8.5
GRAVITY = 9.81
LEVELS = (0.68, 0.9)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


@dataclasses.dataclass(frozen=True)
class Form:
    """A law's form: R_d(theta; flows) and dR_d/dtheta, or (a baseline) U(theta; flows) directly.

    Attributes:
      name: the form's name (`--law NAME`).
      params: names of theta's entries (in the fitted parametrisation).
      formula: the law in words, for outputs.
      predicts: "R_d" (a roughness law, through a model's U_i(R_d)) or "U" (a baseline).
    """

    name: str
    params: tuple[str, ...]
    formula: str
    predicts: str = "R_d"

    def rd(self, theta, flows: Flow):
        """R_d [n] and dR_d/dtheta [n, p] of the flows."""
        h, s, d = flows.depth, flows.slope, flows.sphere_diameter
        th = np.asarray(theta, float)
        if self.name == "constant":
            r = np.full(len(h), np.exp(th[0]))
            return r, r[:, None]
        if self.name == "depth":
            r = np.exp(th[0] + (th[1] + 1.0) * np.log(h))
            return r, r[:, None] * np.stack([np.ones_like(h), np.log(h)], 1)
        if self.name == "depth-slope":
            r = np.exp(th[0] + (th[1] + 1.0) * np.log(h) + th[2] * np.log(s))
            return r, r[:, None] * np.stack([np.ones_like(h), np.log(h), np.log(s)], 1)
        if self.name == "submergence":
            r_inf, r_0, lam = _sigmoid(th[0]), _sigmoid(th[1]), np.exp(th[2])
            e = np.exp(-(h / d) / lam)
            r = d * (r_inf + (r_0 - r_inf) * e)
            jac = np.stack([d * r_inf * (1 - r_inf) * (1 - e), d * r_0 * (1 - r_0) * e,
                            d * (r_0 - r_inf) * e * (h / d) / lam], 1)
            return r, jac
        raise ValueError(f"unknown law form {self.name!r}; expected one of {', '.join(ALL)}")

    def u(self, theta, flows: Flow):
        """A baseline's U [n] and dU/dtheta [n, p] (u* = sqrt(g H S0))."""
        h, s, d = flows.depth, flows.slope, flows.sphere_diameter
        us = np.sqrt(GRAVITY * h * s)
        th = np.asarray(theta, float)
        if self.name == "ferguson":
            a1, a2, x = np.exp(th[0]), np.exp(th[1]), h / d
            root = np.sqrt(a1**2 + a2**2 * x ** (5 / 3))
            f = a1 * a2 * x / root
            # d ln f / d ln a1 = 1 - a1^2 / root^2; d ln f / d ln a2 = 1 - a2^2 x^(5/3) / root^2
            jac = np.stack([f * (1 - a1**2 / root**2), f * (1 - a2**2 * x ** (5 / 3) / root**2)],
                           1)
            return us * f, us[:, None] * jac
        if self.name == "log-law":
            f = (np.log(h) - th[0] - 1.0) / KAPPA + B_R  # theta = ln k_s
            return us * f, -us[:, None] / KAPPA
        raise ValueError(f"unknown baseline {self.name!r}; expected one of {', '.join(BASELINES)}")

    def start(self, rd_own, flows: Flow):
        """A starting theta from each flow's own R_d [n] (nan allowed; None for a baseline)."""
        if self.predicts == "U":
            # Ferguson's (2007) a1, a2; k_s one sphere diameter
            return np.log([6.5, 2.5]) if self.name == "ferguson" else np.array([np.log(0.024)])
        ok = np.isfinite(rd_own) & (rd_own > 0)
        r, h, s = rd_own[ok], flows.depth[ok], flows.slope[ok]
        if self.name == "constant":
            return np.array([np.mean(np.log(r))])
        if self.name == "depth":
            b1, a = np.polyfit(np.log(h), np.log(r), 1)
            return np.array([a, b1 - 1.0])
        if self.name == "depth-slope":
            a = np.stack([np.ones_like(h), np.log(h), np.log(s)], 1)
            c = np.linalg.lstsq(a, np.log(r), rcond=None)[0]
            return np.array([c[0], c[1] - 1.0, c[2]])
        if self.name == "submergence":
            q = np.clip(np.mean(r / flows.sphere_diameter[ok]), 0.05, 0.95)
            return np.array([np.log(q / (1 - q)), np.log(q / (1 - q)), 0.0])
        raise ValueError(f"unknown law form {self.name!r}")

    def values(self, theta) -> dict:
        """theta in the law's own terms, for outputs."""
        th = np.asarray(theta, float)
        if self.name == "constant":
            return {"R_d": float(np.exp(th[0]))}
        if self.name == "depth":
            return {"a": float(np.exp(th[0])), "b": float(th[1])}
        if self.name == "depth-slope":
            return {"a": float(np.exp(th[0])), "b": float(th[1]), "c": float(th[2])}
        if self.name == "submergence":
            return {"r_inf": float(_sigmoid(th[0])), "r_0": float(_sigmoid(th[1])),
                    "lambda": float(np.exp(th[2]))}
        if self.name == "ferguson":
            return {"a1": float(np.exp(th[0])), "a2": float(np.exp(th[1]))}
        if self.name == "log-law":
            return {"k_s": float(np.exp(th[0]))}
        raise ValueError(f"unknown law form {self.name!r}")


FORMS = {f.name: f for f in (
    Form("constant", ("ln R_d",), "R_d = r"),
    Form("depth", ("ln a", "b"), "R_d / H = a H^b (H in m)"),
    Form("depth-slope", ("ln a", "b", "c"), "R_d / H = a H^b S0^c (H in m)"),
    Form("submergence", ("logit r_inf", "logit r_0", "ln lambda"),
         "R_d / d_s = r_inf + (r_0 - r_inf) exp(-(H / d_s) / lambda)"),
)}
BASELINES = {f.name: f for f in (
    Form("ferguson", ("ln a1", "ln a2"),
         "U / u* = a1 a2 (H / d_s) / sqrt(a1^2 + a2^2 (H / d_s)^(5/3))", predicts="U"),
    Form("log-law", ("ln k_s",), "U / u* = (ln(H / k_s) - 1) / 0.41 + 8.5", predicts="U"),
)}
ALL = {**FORMS, **BASELINES}


def form(name: str) -> Form:
    """The form or baseline of this name; ValueError lists the choices."""
    if name not in ALL:
        raise ValueError(f"unknown law form {name!r}; expected one of {', '.join(ALL)}")
    return ALL[name]


@dataclasses.dataclass(frozen=True)
class Prediction:
    """A law's prediction for flows [n]: U, R_d (nan for a baseline), and intervals.

    Attributes:
      u, rd: predicted U [m/s] and R_d [m].
      rel_sd: the relative predictive standard deviation s sqrt(1 + g^T (J^T J)^-1 g).
      lo, hi: {level: U bounds} at each of `LEVELS` [m/s].
    """

    u: np.ndarray
    rd: np.ndarray
    rel_sd: np.ndarray
    lo: dict
    hi: dict


@dataclasses.dataclass(frozen=True)
class Fit:
    """A law fitted to some flows (module docstring).

    Attributes:
      form: the Form.
      theta: fitted parameters [p]; jtj_inv: (J^T J)^-1 [p, p] of the relative residuals.
      s: residual standard deviation of the relative U errors; dof: n - p.
      residuals: the fitted flows' relative errors [n]; index: which flows of the curves.
      ranges: {"H": (min, max), "S0": ..., "d_s": ...} of the fitted flows.
    """

    form: Form
    theta: np.ndarray
    jtj_inv: np.ndarray
    s: float
    dof: int
    residuals: np.ndarray
    index: np.ndarray
    ranges: dict

    def predict(self, curves: Curves | None, index, flows: Flow | None = None) -> Prediction:
        """U, R_d and intervals of the flows curves[index] (or of `flows`, for a baseline)."""
        flows = flows if flows is not None else curves.flows.take(index)
        u, jac, rd = evaluate(self.form, self.theta, curves, index, flows)
        g = jac / u[:, None]
        rel_sd = self.s * np.sqrt(1.0 + np.einsum("ip,pq,iq->i", g, self.jtj_inv, g))
        lo, hi = {}, {}
        for level in LEVELS:
            q = student_t.ppf(0.5 + level / 2, self.dof) if self.dof > 0 else np.inf
            lo[level], hi[level] = u * (1 - q * rel_sd), u * (1 + q * rel_sd)
        return Prediction(u=u, rd=rd, rel_sd=rel_sd, lo=lo, hi=hi)

    def as_dict(self) -> dict:
        cov = self.s**2 * self.jtj_inv
        return {"form": self.form.name, "formula": self.form.formula,
                "theta": self.theta.tolist(), "theta_names": list(self.form.params),
                "values": self.form.values(self.theta), "jtj_inv": self.jtj_inv.tolist(),
                "covariance": cov.tolist(), "s": self.s, "dof": self.dof,
                "ranges": self.ranges}

    @classmethod
    def from_dict(cls, d: dict) -> Fit:
        return cls(form=form(d["form"]), theta=np.asarray(d["theta"], float),
                   jtj_inv=np.asarray(d["jtj_inv"], float), s=float(d["s"]), dof=int(d["dof"]),
                   residuals=np.zeros(0), index=np.zeros(0, int), ranges=d["ranges"])


def evaluate(f: Form, theta, curves: Curves | None, index, flows: Flow):
    """U [n], dU/dtheta [n, p] and R_d [n] (nan for a baseline) of the flows under a form."""
    if f.predicts == "U":
        u, jac = f.u(theta, flows)
        return u, jac, np.full(len(u), np.nan)
    rd, drd = f.rd(theta, flows)
    inside = (rd > R_MIN) & (rd < curves.r_max[np.asarray(index, int)])
    u, dudr = curves.u(rd, index)
    dudr = np.where(inside, dudr, 0.0)  # clipped to the tabulated range: no slope beyond it
    return u, dudr[:, None] * drd, rd


def fit_law(f: Form, curves: Curves, index) -> Fit:
    """Fits form f to the measured U of the flows curves[index] (module docstring).

    Raises ValueError when there are no more flows than parameters (no residual spread)."""
    index = np.asarray(index, int)
    flows = curves.flows.take(index)
    p = len(f.params)
    if len(index) <= p:
        raise ValueError(f"the {f.name} law has {p} parameter(s) and needs more fitting tests"
                         f" than that; got {len(index)}")
    ud = flows.u_data

    def residual(th):
        return evaluate(f, th, curves, index, flows)[0] / ud - 1.0

    def jacobian(th):
        return evaluate(f, th, curves, index, flows)[1] / ud[:, None]

    own = curves.take(index).calibrated() if f.predicts == "R_d" else None
    sol = least_squares(residual, f.start(own, flows), jac=jacobian, method="trf",
                        x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=500)
    r, j = residual(sol.x), jacobian(sol.x)
    dof = len(index) - p
    jtj_inv = np.linalg.pinv(j.T @ j)
    ranges = {"H": [float(flows.depth.min()), float(flows.depth.max())],
              "S0": [float(flows.slope.min()), float(flows.slope.max())],
              "d_s": [float(flows.sphere_diameter.min()), float(flows.sphere_diameter.max())]}
    return Fit(form=f, theta=sol.x, jtj_inv=jtj_inv, s=float(np.sqrt(np.sum(r**2) / dof)),
               dof=dof, residuals=r, index=index, ranges=ranges)
