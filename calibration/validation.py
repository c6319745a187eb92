"""A law's predictions for tests its fit did not see, and how honest their intervals are.

Schemes (each a list of folds: the tests fitted, the tests predicted):
- `split`: fit the given tests (default: the reference study's role-C tests), predict the rest;
- `leave_one_out`: each test predicted from a fit to all the others;
- `leave_slope_out`: each slope series predicted from the other two.

**Declared before any scoring (the default form and outliers).** The default form is chosen by
`select`: among `laws.FORMS`, the one with the smallest leave-one-out RMS relative U error on
the fitting tests, except that a form with fewer parameters is preferred while its error is
within `PARSIMONY` (5 %) of the best. No test is dropped as an outlier: the twelve tests scatter
by about 10 % in U around any smooth law (S002H60 and S003H50 the farthest), and the intervals
are made to say so rather than a law tuned to fewer tests. The default's own error is estimated
by nested leave-one-out (`nested_leave_one_out`): the choice of form is repeated inside each
fold, on that fold's fitting tests only.

Scores over the predicted tests (`score`): mean, median and largest |U error|; the coverage of
the 68 % and 90 % intervals (the share of measured U inside); their mean relative half-width;
and the mean interval score of the 90 % interval, (hi - lo) + (2 / alpha) (lo - U)+ + (2 / alpha)
(U - hi)+ with alpha = 0.1, relative to U (Gneiting & Raftery 2007, Eq. 43; lower is better).
"""

from __future__ import annotations

import numpy as np

from calibration import laws
from calibration.curves import Curves

PARSIMONY = 0.05
RULE = ("default form: among constant, depth, depth-slope and submergence, the smallest"
        " leave-one-out RMS relative U error on the fitting tests, a form with fewer parameters"
        " preferred while within 5 % of the best; no test dropped as an outlier")


def split(curves: Curves, fit_ids) -> list:
    """One fold: fit the tests named, predict the others."""
    ids = curves.flows.test_id
    missing = [t for t in fit_ids if t not in ids]
    if missing:
        raise ValueError(f"--fit-tests names {', '.join(missing)}, which are not among the tests"
                         f" calibrated ({', '.join(ids)})")
    fit = np.array([i for i, t in enumerate(ids) if t in fit_ids])
    rest = np.array([i for i, t in enumerate(ids) if t not in fit_ids])
    return [(fit, rest)] if len(rest) else [(fit, fit[:0])]


def leave_one_out(n: int) -> list:
    all_ = np.arange(n)
    return [(np.delete(all_, i), np.array([i])) for i in range(n)]


def leave_slope_out(curves: Curves) -> list:
    s = np.round(curves.flows.slope, 6)
    return [(np.flatnonzero(s != v), np.flatnonzero(s == v)) for v in np.unique(s)]


def predict_folds(form: laws.Form, curves: Curves, folds) -> dict:
    """Each predicted test's prediction from its fold's fit: {index: (Prediction of one, Fit)}.
    A fold with no more fitting tests than the form has parameters predicts nothing."""
    out = {}
    for fit_idx, pred_idx in folds:
        if not len(pred_idx) or len(fit_idx) <= len(form.params):
            continue
        fit = laws.fit_law(form, curves, fit_idx)
        pred = fit.predict(curves, pred_idx)
        for k, i in enumerate(pred_idx):
            out[int(i)] = (_one(pred, k), fit)
    return out


def _one(pred: laws.Prediction, k: int) -> laws.Prediction:
    return laws.Prediction(u=pred.u[k:k + 1], rd=pred.rd[k:k + 1],
                           rel_sd=pred.rel_sd[k:k + 1],
                           lo={lv: v[k:k + 1] for lv, v in pred.lo.items()},
                           hi={lv: v[k:k + 1] for lv, v in pred.hi.items()})


def loo_rms(form: laws.Form, curves: Curves, index) -> float:
    """Leave-one-out RMS relative U error of a form over the tests `index` (inner folds)."""
    index = np.asarray(index, int)
    errors = []
    for k in range(len(index)):
        fit = laws.fit_law(form, curves, np.delete(index, k))
        u = fit.predict(curves, index[k:k + 1]).u[0]
        errors.append(u / curves.flows.u_data[index[k]] - 1.0)
    return float(np.sqrt(np.mean(np.square(errors))))


def select(curves: Curves, index, forms=None) -> tuple[laws.Form, dict]:
    """The declared rule (module docstring): the default form for the tests `index`, and each
    form's leave-one-out RMS error there."""
    forms = list(forms or laws.FORMS.values())
    rms = {}
    for f in forms:
        if len(index) - 1 > len(f.params):  # each inner fit needs a residual spread
            rms[f.name] = loo_rms(f, curves, index)
    if not rms:
        raise ValueError(f"{len(index)} tests are too few to choose a form by leave-one-out")
    best = min(rms.values())
    ok = [f for f in forms if f.name in rms and rms[f.name] <= best * (1 + PARSIMONY)]
    return min(ok, key=lambda f: (len(f.params), rms[f.name])), rms


def nested_leave_one_out(curves: Curves, index=None) -> dict:
    """The default rule's own predictions: in each outer fold the form is chosen on the fold's
    fitting tests (inner leave-one-out), fitted there, and the left-out test predicted.
    Returns {index: (Prediction, Fit)} like `predict_folds`."""
    index = np.arange(len(curves.flows)) if index is None else np.asarray(index, int)
    out = {}
    for k in range(len(index)):
        inner = np.delete(index, k)
        chosen, _ = select(curves, inner)
        fit = laws.fit_law(chosen, curves, inner)
        out[int(index[k])] = (fit.predict(curves, index[k:k + 1]), fit)
    return out


def score(curves: Curves, predictions: dict) -> dict:
    """Scores of predictions {index: (Prediction, Fit)} against the measured U (module
    docstring)."""
    idx = np.array(sorted(predictions))
    if not len(idx):
        return {"n": 0}
    ud = curves.flows.u_data[idx]
    u = np.array([predictions[i][0].u[0] for i in idx])
    err = np.abs(u / ud - 1.0)
    out = {"n": int(len(idx)), "mean_abs_U_error": float(err.mean()),
           "median_abs_U_error": float(np.median(err)), "max_abs_U_error": float(err.max()),
           "worst": curves.flows.test_id[int(idx[np.argmax(err)])]}
    for level in laws.LEVELS:
        lo = np.array([predictions[i][0].lo[level][0] for i in idx])
        hi = np.array([predictions[i][0].hi[level][0] for i in idx])
        tag = f"{round(100 * level)}"
        out[f"coverage_{tag}"] = float(np.mean((ud >= lo) & (ud <= hi)))
        out[f"covered_{tag}"] = int(np.sum((ud >= lo) & (ud <= hi)))
        out[f"mean_half_width_{tag}"] = float(np.mean(0.5 * (hi - lo) / ud))
        alpha = 1.0 - level
        interval = (hi - lo) + (2 / alpha) * (np.maximum(lo - ud, 0) + np.maximum(ud - hi, 0))
        out[f"interval_score_{tag}"] = float(np.mean(interval / ud))
    return out


def rows(curves: Curves, predictions: dict, *, fitted=None, rd_calibrated=None,
         baseline=None) -> list[dict]:
    """validation.csv's rows (`laws` module docstring; docs/guide.md explains each column), one
    per test: predicted (in `predictions`) or fitted (`fitted`: (Prediction of all, Fit) of the
    fit whose own tests they are, in-sample)."""
    f = curves.flows
    out = []
    for i in range(len(f)):
        if i in predictions:
            p, k, use = predictions[i][0], 0, "predicted"
        elif fitted is not None and i in fitted[1].index:
            p, k, use = fitted[0], int(np.flatnonzero(fitted[1].index == i)[0]), "fitted"
        else:
            continue
        row = {"test_id": f.test_id[i], "role": f.role[i], "use": use, "H": f.depth[i],
               "S0": f.slope[i], "d_s": f.sphere_diameter[i], "U_data": f.u_data[i],
               "U_predicted": p.u[k],
               "U_error": p.u[k] / f.u_data[i] - 1.0,
               "U_lo": p.lo[0.9][k], "U_hi": p.hi[0.9][k],
               "U_lo68": p.lo[0.68][k], "U_hi68": p.hi[0.68][k],
               "R_d_predicted": p.rd[k],
               "R_d_calibrated": np.nan if rd_calibrated is None else rd_calibrated[i],
               "U_baseline": np.nan}
        if baseline is not None and i in baseline:
            row["U_baseline"] = baseline[i][0].u[0]
        out.append(row)
    return out


VALIDATION_COLUMNS = ("test_id", "role", "use", "H", "S0", "d_s", "U_data", "U_predicted",
                      "U_error", "U_lo", "U_hi", "U_lo68", "U_hi68", "R_d_predicted",
                      "R_d_calibrated", "U_baseline")
