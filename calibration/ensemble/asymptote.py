"""A member's relaxing U(t): its fitted asymptote and its drift between windows.

**Run length (Choice).** The default 8 s, averaged over its last 4 s, and each member's window
averages corrected to the asymptote of an exponential fitted to its U(t) (`asymptote`; its
uncertainty goes into the search's interval). From the column start the 2D flow relaxes by 0.04
to 0.5 % with e-folding times of 2.4 to 13 s; measured on the 30 s runs' series cut at 8 s, the
estimate of the asymptote is within 2.4e-4 of the 25 to 30 s mean for the twelve tests' 36
members at c_0 = 10 m/s (the raw 4 s window: up to 1.6e-3), and 4.1e-4 at 5 m/s with full
gravity, the largest relaxation seen. The earlier choice (30 s, last 5 s, no fit) rested on the
long runs of the consistent scheme: at 30 s all twelve tests were within 0.03 % of their U at
40 to 80 s. Each member's own drift over its last two windows is reported (`drift`) and a
member whose drift exceeds the steady test's 2 % is flagged unsteady.
"""

from __future__ import annotations

import numpy as np

STEADY_TOL = 0.02  # the spec's steady test: successive window means within 2 %

ASYMPTOTE_SKIP = 1.0  # [s] the start's fast (acoustic) transient, left out of the fit
# Relaxation times the fit tries [s]. Measured from the column start on the twelve tests' 30 s
# runs (benchmarks/results/calibration_cost/): 2.4 to 13 s. A longer one cannot be told from a
# drift within a run of a few seconds, and is not tried (a fit that ends at the bound says so by
# an error as large as its correction).
TAU_MAX = 30.0
_TAUS = np.geomspace(0.5, TAU_MAX, 4001)


def asymptote(t, u, window: float, skip: float = ASYMPTOTE_SKIP):
    """The asymptote of a relaxing series u(t) and what it changes in its last window's mean.

    Fits u = U_inf + A exp(-(t - t_end) / tau) to the points with t >= skip: for each tau of a
    log-spaced grid (0.5 s to TAU_MAX) U_inf and A by linear least squares, tau the one with the
    least residual. Returns (correction, error, tau): correction = U_inf / m - 1 with m the
    series' mean over the last `window` s, and error the half-range of U_inf / m over every tau
    whose residual is within 4 variances of the best (a 2-sigma profile interval), or the
    change of the correction when the fit starts 1 s later, whichever is larger; where the best
    tau is TAU_MAX (a drift, not a resolved relaxation) the error is at least the correction.
    A series too short to fit (fewer than 6 points) gives (0, nan, nan).
    """
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    ok = np.isfinite(u)
    t, u = t[ok], u[ok]
    if t.size == 0:
        return 0.0, float("nan"), float("nan")
    m = float(np.mean(u[t > t[-1] - window + 1e-9]))

    def fit(t0):
        keep = t >= t0
        tt, uu = t[keep], u[keep]
        if tt.size < 6:
            return None
        # for every tau at once: u = U_inf + A e, e = exp((t_end - t) / tau), least squares
        e = np.exp((tt[-1] - tt)[None, :] / _TAUS[:, None])
        de = e - e.mean(1, keepdims=True)
        du = uu - uu.mean()
        a = (de @ du) / np.maximum(np.sum(de * de, 1), 1e-300)
        uinf = uu.mean() - a * e.mean(1)
        rss = np.sum((du[None, :] - a[:, None] * de) ** 2, 1)
        best = int(np.argmin(rss))
        near = rss <= rss[best] + 4.0 * rss[best] / max(tt.size - 3, 1)
        return uinf[best], 0.5 * float(np.ptp(uinf[near])), float(_TAUS[best])

    first = fit(skip)
    if first is None:
        return 0.0, float("nan"), float("nan")
    later = fit(skip + 1.0)
    u_inf, half, tau = first
    err = max(half, abs(later[0] - u_inf) if later is not None else 0.0)
    if tau >= TAU_MAX * (1 - 1e-9):
        err = max(err, abs(u_inf - m))
    scale = max(abs(m), 1e-30)
    return u_inf / scale - 1.0, err / scale, tau



def _drift(t, u, window) -> np.ndarray:
    """Relative change of each member's mean U between the last two windows ([members])."""
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    if t.size == 0:
        return np.full(u.shape[1:], np.nan)
    last = t > t[-1] - window + 1e-9
    prev = (t > t[-1] - 2 * window + 1e-9) & ~last
    if not prev.any() or not last.any():
        return np.full(u.shape[1:], np.nan)
    a, b = u[prev].mean(0), u[last].mean(0)
    return (b - a) / np.maximum(np.abs(b), 1e-30)
