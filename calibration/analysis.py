"""The study's analysis of calibrated R_d values (spec section 8), automated.

- R_d/H = a H^b, fitted to the calibration (role C) tests by least squares in log-log; the fit
  predicts R_d of the validation (role V) tests, compared with their own calibrated values;
- R_d/H = a u*^b, one power law per bed slope;
- R_d/(S0 H) = a u*^b, one law for all tests.

    study = fit_study(results)        # results: list of fit.Calibration
    study["depth_law"]["a"], study["validation"]   # -> fit.json
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class PowerLaw:
    """y = a x^b fitted as log y = log a + b log x (ordinary least squares).

    Attributes:
      a, b: coefficient and exponent.
      r2: coefficient of determination of the log-log fit (nan for two points).
      n: points fitted.
      x_range: (min, max) of the fitted x.
    """

    a: float
    b: float
    r2: float
    n: int
    x_range: tuple[float, float]

    def __call__(self, x):
        return self.a * np.asarray(x, float) ** self.b

    def as_dict(self) -> dict:
        return {"a": self.a, "b": self.b, "r2": self.r2, "n": self.n,
                "x_range": list(self.x_range)}


def fit_power_law(x, y) -> PowerLaw:
    """Least-squares fit of log y = log a + b log x.

    Args:
      x, y: positive samples [N], N >= 2 with at least two distinct x.

    Raises:
      ValueError if the data cannot determine a power law.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2 or np.unique(x[ok]).size < 2:
        raise ValueError(f"a power law needs at least two points with distinct positive x; got"
                         f" {int(ok.sum())} usable point(s)")
    lx, ly = np.log(x[ok]), np.log(y[ok])
    b, loga = np.polyfit(lx, ly, 1)
    resid = ly - (loga + b * lx)
    ss = np.sum((ly - ly.mean()) ** 2)
    r2 = float(1 - np.sum(resid**2) / ss) if ok.sum() > 2 and ss > 0 else float("nan")
    return PowerLaw(a=float(np.exp(loga)), b=float(b), r2=r2, n=int(ok.sum()),
                    x_range=(float(x[ok].min()), float(x[ok].max())))


def _try(x, y):
    try:
        return fit_power_law(x, y), None
    except ValueError as e:
        return None, str(e)


def fit_study(results) -> dict:
    """The study's power laws from calibrations (fit.Calibration, one per test).

    Returns a JSON-ready dict:
      depth_law: R_d/H = a H^b on the C tests (H in m), or null with `depth_law_note`;
      validation: per V test, H, calibrated R_d/H, predicted R_d/H and R_d, relative error;
      slope_laws: {S0: R_d/H = a u*^b} over all tests of that slope (u* in m/s);
      shear_law: R_d/(S0 H) = a u*^b over all tests.
    """
    rows = [{"test_id": r.profile.test_id, "role": r.profile.role, "H": r.profile.depth,
             "S0": r.profile.slope, "u_star": r.profile.u_star, "R_d": r.rd,
             "R_d/H": r.rd / r.profile.depth} for r in results]
    c = [row for row in rows if row["role"] == "C"]
    v = [row for row in rows if row["role"] == "V"]
    out = {"tests": rows, "units": "H [m], u* [m/s], R_d [m]"}
    law, note = _try([row["H"] for row in c], [row["R_d/H"] for row in c])
    out["depth_law"] = None if law is None else law.as_dict()
    out["depth_law_form"] = "R_d/H = a H^b (fitted to the role-C tests)"
    if note:
        out["depth_law_note"] = f"not fitted: {note} (calibrate more role-C tests)"
    val = []
    if law is not None:
        for row in v:
            pred = float(law(row["H"]))
            val.append({"test_id": row["test_id"], "H": row["H"], "R_d/H": row["R_d/H"],
                        "predicted_R_d/H": pred, "predicted_R_d": pred * row["H"],
                        "relative_error": (row["R_d/H"] - pred) / pred})
    out["validation"] = val
    if val:
        err = np.array([x["relative_error"] for x in val])
        out["validation_summary"] = {"mean_abs_relative_error": float(np.mean(np.abs(err))),
                                     "max_abs_relative_error": float(np.max(np.abs(err)))}
    out["slope_laws"] = {}
    out["slope_laws_form"] = "R_d/H = a u*^b, one law per bed slope S0 (all tests of that slope)"
    for s0 in sorted({row["S0"] for row in rows}):
        sel = [row for row in rows if row["S0"] == s0]
        law_s, note_s = _try([row["u_star"] for row in sel], [row["R_d/H"] for row in sel])
        out["slope_laws"][f"{s0:g}"] = law_s.as_dict() if law_s else {"note": note_s}
    law_all, note_all = _try([row["u_star"] for row in rows],
                             [row["R_d"] / (row["S0"] * row["H"]) for row in rows])
    out["shear_law"] = law_all.as_dict() if law_all else {"note": note_all}
    out["shear_law_form"] = "R_d/(S0 H) = a u*^b (all tests)"
    return out
