"""What the particle size does to R_d, and the intervals that say what is uncertain (issue 26).

    res = ladder(profiles, loss="bulk")      # the lattice column at 4, 3, 2, 1 mm, the continuum
    res.limit, res.limit_err                  # R_d extrapolated to d_p -> 0, and its error
    lo, hi = res.interval(i, rd, dp)          # the resolution interval of an R_d found at d_p

A calibrated R_d is a parameter of the model at its particle spacing d_p: the SPH discretisation
of the near-bed shear and of the drag strips changes with d_p (docs/results.md, "R_d against
d_p"). The lattice column is the 2D scheme's exact 1D reduction and costs seconds, so it measures
that dependence for each test:

- **the ladder**: R_d of the scheme's lattice column calibrated at each d_p of `LADDER` (and at
  the user's d_p), the continuum column (the finite-volume limit of the same equations, 400
  stretched cells, W_d's strip 2 mm high as in every continuum result of the project) beside it;
- **the limit (Choice)**: a least-squares line R_d(d_p) = R_0 + a d_p through the ladder, its
  intercept R_0. Its error combines the intercept's standard error and the distance from R_0 to
  the continuum column's R_d, the independent estimate of the same limit:
  err = sqrt(se^2 + (R_0 - R_continuum)^2). Why a line: the lattice's error is first order in d_p
  near the bed (the drag strips and the near-wall shear are resolved by rows d_p apart), and a
  fit of more terms through four points would follow the scatter of where the rows fall relative
  to the zone;
- **the resolution interval** of an R_d found at d_p: [min(R, R_0' - err'), max(R, R_0' + err')],
  where R_0' and err' are the limit and its error carried to that model by the ratio
  R / R_lattice(d_p) (the 2D solver's R_d is within a few per cent of its lattice column's at the
  same d_p, so the ratio transfers the column's d_p -> 0 correction). It contains both the answer
  at d_p and the converged R_d, which is what a user needs to know of it;
- **the datum sensitivity**: R_d under the other reading of the same data (`jaxsph.datum`), a
  separate column, not an interval: it is a choice, not an uncertainty of the fit.

The ensemble interval of the 2D calibration (R_d_lo, R_d_hi) measures the particle arrangement's
effect; these intervals are beside it in calibration.csv, each in its own columns.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from calibration import fit
from calibration.models import ColumnModel, column_depth

LADDER = (0.004, 0.003, 0.002, 0.001)


@dataclasses.dataclass
class Resolution:
    """R_d of each test along the d_p ladder and its extrapolated limit (module docstring).

    Attributes:
      test_ids: [T] the tests.
      dps: [L] the ladder's particle spacings [m], decreasing.
      lattice: [T, L] R_d of the lattice column at each d_p [m].
      continuum: [T] R_d of the continuum column [m].
      limit, limit_err: [T] R_0 and its error [m].
      slope: [T] dR_d / dd_p of the fitted line [-].
      seconds: wall time of the ladder [s].
      configs: {d_p: the lattice column's ColumnConfig} of each rung (all with one padded row
        count, so that one compiled program serves every rung: `column`).
    """

    test_ids: list
    dps: np.ndarray
    lattice: np.ndarray
    continuum: np.ndarray
    limit: np.ndarray
    limit_err: np.ndarray
    slope: np.ndarray
    seconds: float
    configs: dict = dataclasses.field(default_factory=dict)

    def column(self, dp: float, **kw):
        """A lattice `ColumnModel` at d_p that shares the ladder's compiled program (its
        configuration with d_p replaced: d_p is traced)."""
        base = next(iter(self.configs.values()))
        return ColumnModel(base.replace(dp=float(dp)), **kw)

    def at(self, i: int, dp: float) -> float:
        """R_d of test i's lattice column at d_p (one of the ladder's)."""
        j = int(np.flatnonzero(np.isclose(self.dps, dp, rtol=0, atol=1e-12))[0])
        return float(self.lattice[i, j])

    def carried(self, i: int, rd: float, dp: float) -> tuple[float, float]:
        """(R_0, err) carried to a model whose R_d at d_p is rd (module docstring)."""
        ratio = rd / self.at(i, dp)
        return float(self.limit[i] * ratio), float(self.limit_err[i] * ratio)

    def interval(self, i: int, rd: float, dp: float) -> tuple[float, float]:
        """The resolution interval of an R_d found at d_p for test i [m]."""
        r0, err = self.carried(i, rd, dp)
        return min(rd, r0 - err), max(rd, r0 + err)

    def rows(self) -> list[dict]:
        """resolution.csv: one row per test, R_d at each d_p, the continuum's, the limit."""
        out = []
        for i, t in enumerate(self.test_ids):
            row = {"test_id": t}
            row.update({f"R_d_lattice_{1e3 * dp:g}mm": float(self.lattice[i, j])
                        for j, dp in enumerate(self.dps)})
            row.update({"R_d_continuum": float(self.continuum[i]),
                        "R_d_dp0": float(self.limit[i]), "R_d_dp0_err": float(self.limit_err[i]),
                        "dRd_ddp": float(self.slope[i])})
            out.append(row)
        return out


def extrapolate(dps, rd, continuum):
    """(R_0, err, slope) of the least-squares line through (dps [L], rd [L]) (module docstring);
    with two points the line is exact and err is the distance to the continuum alone."""
    x = np.asarray(dps, float)
    y = np.asarray(rd, float)
    a = np.stack([np.ones_like(x), x], -1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    dof = len(x) - 2
    if dof > 0:
        resid = y - a @ coef
        cov = np.linalg.inv(a.T @ a) * float(resid @ resid) / dof
        se = float(np.sqrt(cov[0, 0]))
    else:
        se = 0.0
    r0 = float(coef[0])
    return r0, float(np.hypot(se, r0 - continuum)), float(coef[1])


def rung_configs(profiles, dps, *, turbulence: str = "mixing-length", scheme: str = "consistent",
                 near_bed: dict | None = None) -> dict:
    """{d_p: ColumnConfig} of the ladder's lattice columns, with one padded row count for every
    rung (the finest's, over both datums' depths): d_p is traced (`common.split_static`), so
    the rungs share one compiled program. Measured on the twelve tests at 4, 3, 2, 1 mm: 46 s
    for the four rungs against 74 s with a program each (20 to 30 s of compilation each on this
    CPU against 0.4 to 4 s of solving), the R_d equal to 4e-8."""
    from jaxsph.columns import ColumnConfig

    depth = max(column_depth(profiles), column_depth(other_datum(profiles)))
    rows = max(int(round(depth / float(min(dps)))), 1)
    return {float(dp): ColumnConfig(model="lattice", dp=float(dp), turbulence=turbulence,
                                    scheme=scheme, max_depth=depth, max_rows=rows,
                                    **(near_bed or {})) for dp in dps}


def ladder(profiles, *, loss: str, turbulence: str = "mixing-length",
           scheme: str = "consistent", near_bed: dict | None = None, dps=LADDER,
           known: dict | None = None, continuum=None, log=None) -> Resolution:
    """The lattice column's R_d of every profile at each d_p of `dps` and the continuum
    column's, with the limit d_p -> 0 (module docstring). One vmapped sweep per d_p.

    known: {d_p: R_d [T]} already calibrated (by the same lattice column and loss), and
    continuum: the continuum column's R_d [T] if already calibrated; neither is run again."""
    from jaxsph.columns import ColumnConfig

    t0 = time.perf_counter()
    say = log or (lambda *a: None)
    dps = np.array(sorted({float(d) for d in dps}, reverse=True))
    known = {float(k): np.asarray(v, float) for k, v in (known or {}).items()}
    configs = rung_configs(profiles, dps, turbulence=turbulence, scheme=scheme,
                           near_bed=near_bed)
    lattice = np.zeros((len(profiles), len(dps)))
    for j, dp in enumerate(dps):
        hit = [v for k, v in known.items() if abs(k - dp) < 1e-12]
        if hit:
            lattice[:, j] = hit[0]
            continue
        model = ColumnModel(configs[float(dp)])
        model.check(profiles)
        lattice[:, j] = [r.rd for r in fit.sweep(model, profiles, loss=loss)]
        say(f"resolution: lattice column at d_p = {1e3 * dp:g} mm done")
    if continuum is None:
        cont = ColumnModel(ColumnConfig(model="continuum", dp=0.002, turbulence=turbulence,
                                        max_depth=column_depth(profiles)))
        continuum = [r.rd for r in fit.sweep(cont, profiles, loss=loss)]
    continuum = np.asarray(continuum, float)
    fits = [extrapolate(dps, lattice[i], continuum[i]) for i in range(len(profiles))]
    return Resolution(test_ids=[p.test_id for p in profiles], dps=dps, lattice=lattice,
                      continuum=continuum, limit=np.array([f[0] for f in fits]),
                      limit_err=np.array([f[1] for f in fits]),
                      slope=np.array([f[2] for f in fits]),
                      seconds=time.perf_counter() - t0, configs=configs)


def other_datum(profiles):
    """The same profiles read in the other datum (crest <-> bed, offset dropped), for the datum
    sensitivity column."""
    from jaxsph.datum import Datum

    return [dataclasses.replace(p, datum=Datum("bed") if p.datum.crest else Datum("crest"))
            for p in profiles]
