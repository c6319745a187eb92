"""Figures of a calibration, after the paper's Figs. 4, 7, 8, 10 and 11.

    paths = study_figures(results, study, out_dir)

- calibrated_profiles.png (Fig. 7): model profiles at the calibrated R_d against the references;
  a reconstruction is labelled "RECONSTRUCTION (log law from measured U)" in the legend;
- rd_over_h_vs_depth.png (Fig. 8): R_d/H against H, C tests filled, V tests open, fitted curve;
- rd_over_h_vs_ustar.png (Fig. 10): R_d/H against u*, one law per slope;
- rd_shear_vs_ustar.png (Fig. 11): R_d/(S0 H) against u*, one law for all;
- sweep_curves.png (Fig. 4): velocity MAE against R_d from the sweep (or along the descent).
"""

from __future__ import annotations

import os
import sys

import matplotlib

if "ipykernel" not in sys.modules:  # (a notebook keeps its inline backend, so figures show)
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from calibration.data import RECONSTRUCTION_LABEL  # noqa: E402

MARKERS = {"C": "o", "V": "s", "-": "^"}


def _save(fig, path):
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def _reference_label(profile) -> str:
    return RECONSTRUCTION_LABEL if profile.reconstructed else "measured"


def calibrated_profiles(results, path, *, max_panels: int = 12):
    """Model at the calibrated R_d (line) against each reference (markers), u/u* vs z/H."""
    sel = results[:max_panels]
    ncol = min(4, len(sel))
    nrow = int(np.ceil(len(sel) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 3.0 * nrow), squeeze=False,
                             sharey=True)
    for ax, r in zip(axes.ravel(), sel, strict=False):
        p = r.profile
        us = p.u_star
        ax.plot(p.u / us, p.z / p.depth, "ko", ms=3.5, mfc="none", label=_reference_label(p))
        # (the model's u is 0 at the datum only when the datum is the zero-velocity plane)
        z = np.concatenate([[0.0], p.z]) if not p.datum.crest else p.z
        u = np.concatenate([[0.0], r.u_model]) if not p.datum.crest else r.u_model
        ax.plot(u / us, z / p.depth, "C0-", lw=1.5,
                label=f"{r.model}, R_d = {1e3 * r.rd:.2f} mm")
        crest = r.rd - float(p.datum.shift(r.rd))  # the crests, above the datum
        ax.axhline(crest / p.depth, color="0.6", lw=0.8, ls=":")
        ax.set_title(f"{p.test_id} ({p.role})", fontsize=9)
        ax.set_xlabel("u / u*")
        ax.legend(fontsize=6.5, loc="upper left")
    for ax in axes[:, 0]:
        ax.set_ylabel(f"{sel[0].profile.datum.axis_label()} / H")
    for ax in axes.ravel()[len(sel):]:
        ax.set_visible(False)
    kinds = {_reference_label(r.profile) for r in sel}
    fig.suptitle("Calibrated profiles against the reference: " + " / ".join(sorted(kinds))
                 + f" (dotted: the sphere crests)\n{_title(sel)}", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _law_curve(ax, law, label, color="C3", var="u*"):
    if not law or "a" not in law:
        return
    x = np.geomspace(law["x_range"][0], law["x_range"][1], 50)
    ax.plot(x, law["a"] * x ** law["b"], "-", color=color, lw=1.2,
            label=f"{label}: {law['a']:.3g} {var}^{law['b']:.3f}")


def rd_over_h_vs_depth(results, study, path):
    fig, ax = plt.subplots(figsize=(5, 4))
    for role, fill in (("C", True), ("V", False), ("-", True)):
        sel = [r for r in results if r.profile.role == role]
        if sel:
            ax.plot([r.profile.depth for r in sel], [r.rd_over_h for r in sel], MARKERS[role],
                    color="k", mfc="k" if fill else "none",
                    label={"C": "calibration tests (C)", "V": "validation tests (V)",
                           "-": "other profiles"}[role])
            lo = np.array([r.extra.get("R_d_lo", np.nan) for r in sel], float)
            hi = np.array([r.extra.get("R_d_hi", np.nan) for r in sel], float)
            if np.isfinite(lo).any():  # the 2D ensemble's interval of R_d
                h = np.array([r.profile.depth for r in sel])
                y = np.array([r.rd_over_h for r in sel])
                ax.errorbar(h, y, yerr=[np.clip(y - lo / h, 0, None), np.clip(hi / h - y, 0, None)],
                            fmt="none", ecolor="k", elinewidth=0.8, capsize=2)
    law = study.get("depth_law")
    if law:
        x = np.linspace(min(r.profile.depth for r in results),
                        max(r.profile.depth for r in results), 50)
        ax.plot(x, law["a"] * x ** law["b"], "C3-",
                label=f"fit to C: R_d/H = {law['a']:.3g} H^{law['b']:.3f}")
    ax.set_xlabel("H [m]")
    ax.set_ylabel("R_d / H")
    ax.legend(fontsize=8)
    ax.set_title(_title(results), fontsize=9)
    return _save(fig, path)


def rd_over_h_vs_ustar(results, study, path):
    fig, ax = plt.subplots(figsize=(5, 4))
    slopes = sorted({r.profile.slope for r in results})
    for k, s0 in enumerate(slopes):
        sel = [r for r in results if r.profile.slope == s0]
        ax.plot([r.profile.u_star for r in sel], [r.rd_over_h for r in sel], "o",
                color=f"C{k}", label=f"S0 = {s0:g}")
        _law_curve(ax, study.get("slope_laws", {}).get(f"{s0:g}"), f"S0 = {s0:g}", f"C{k}")
    ax.set_xlabel("u* [m/s]")
    ax.set_ylabel("R_d / H")
    ax.legend(fontsize=7)
    ax.set_title(_title(results), fontsize=9)
    return _save(fig, path)


def rd_shear_vs_ustar(results, study, path):
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot([r.profile.u_star for r in results],
            [r.rd / (r.profile.slope * r.profile.depth) for r in results], "ko",
            label="calibrated tests")
    _law_curve(ax, study.get("shear_law"), "all tests")
    ax.set_xlabel("u* [m/s]")
    ax.set_ylabel("R_d / (S0 H)")
    ax.legend(fontsize=8)
    ax.set_title(_title(results), fontsize=9)
    return _save(fig, path)


def sweep_curves(results, path):
    """The loss against R_d: every evaluated point of the sweep stages, or the descent's path."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, r in enumerate(results):
        h = r.history.get("descent", r.history) if r.method == "gradient" else r.history
        if "rd" not in h:
            continue
        x, y = np.asarray(h["rd"]), np.asarray(h["objective"])
        if not y.size:
            continue
        color = f"C{k % 10}"
        if r.method == "sweep":
            order = np.argsort(x)
            ax.plot(1e3 * x[order], y[order], "-", color=color, lw=1, label=r.profile.test_id)
            ax.plot(1e3 * x, y, ".", color=color, ms=3)
        else:
            ax.plot(1e3 * x, y, ".-", color=color, lw=0.6, ms=2, label=r.profile.test_id)
        ax.plot(1e3 * r.rd, r.history["objective"][-1] if r.method == "gradient" else np.min(y),
                "*", color=color, ms=9)
    ax.set_yscale("log")
    ax.set_xlabel("R_d [mm]")
    loss = results[0].loss if results else "mae"
    ax.set_ylabel("velocity MAE [m/s]" if loss == "mae" else "|U_model - U_data| [m/s]")
    ax.legend(fontsize=6.5, ncol=2)
    ax.set_title(_title(results) + ("  (stars: calibrated)"), fontsize=9)
    return _save(fig, path)


def column_vs_2d(results, column_results, path, continuum=None):
    """The 2D R_d (with the ensemble's interval) against the lattice column's R_d per test (and
    against the continuum column's, open markers, when given)."""
    fig, ax = plt.subplots(figsize=(5, 4.2))
    c = np.array([r.rd for r in column_results]) * 1e3
    d = np.array([r.rd for r in results]) * 1e3
    lo = np.array([r.extra.get("R_d_lo", np.nan) for r in results], float) * 1e3
    hi = np.array([r.extra.get("R_d_hi", np.nan) for r in results], float) * 1e3
    ax.errorbar(c, d, yerr=[np.clip(d - lo, 0, None), np.clip(hi - d, 0, None)], fmt="ko",
                ms=4, capsize=2, elinewidth=0.8, label="against the mirrored lattice column")
    if continuum is not None:
        cc = np.array([r.rd for r in continuum]) * 1e3
        ax.plot(cc, d, "o", color="C0", mfc="none", ms=4,
                label="against the continuum column")
        c = np.concatenate([c, cc])
    for x, y, r in zip(c, d, results, strict=False):
        ax.annotate(r.profile.test_id, (x, y), fontsize=6, xytext=(3, 3),
                    textcoords="offset points")
    top = 1.1 * max(np.nanmax(c), np.nanmax(d))
    ax.plot([0, top], [0, top], "0.6", lw=0.8, label="2D = column")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_xlabel("R_d of the column [mm]")
    ax.set_ylabel("R_d of the 2D particle solver [mm]")
    ax.legend(fontsize=8)
    ax.set_title(_title(results), fontsize=9)
    return _save(fig, path)


def rd_against_dp(res, results, path):
    """R_d against d_p per test: the lattice column's ladder (dots) and its fitted line to
    d_p -> 0 (the limit with its error bar at 0), the continuum column's R_d (dashed), and the
    calibrated answer (star) with its resolution interval (calibration/resolution.py)."""
    n = len(res.test_ids)
    ncol = min(4, n)
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.0 * ncol, 2.6 * nrow), squeeze=False)
    x = np.linspace(0.0, 1e3 * res.dps.max(), 20)
    for i, ax in enumerate(axes.ravel()):
        if i >= n:
            ax.set_visible(False)
            continue
        ax.plot(1e3 * res.dps, 1e3 * res.lattice[i], "ko", ms=3.5, label="lattice column")
        ax.plot(x, 1e3 * (res.limit[i] + res.slope[i] * x / 1e3), "k-", lw=0.8)
        ax.errorbar([0.0], [1e3 * res.limit[i]], yerr=[1e3 * res.limit_err[i]], fmt="ks",
                    ms=4, capsize=3, label="d_p -> 0")
        ax.axhline(1e3 * res.continuum[i], color="C0", ls="--", lw=0.8,
                   label="continuum column")
        r = next((r for r in results if r.profile.test_id == res.test_ids[i]), None)
        if r is not None and "R_d_res_lo" in r.extra:
            dp = 1e3 * r.extra["dp"]
            lo, hi = r.extra["R_d_res_lo"], r.extra["R_d_res_hi"]
            ax.errorbar([dp], [1e3 * r.rd], yerr=[[1e3 * (r.rd - lo)], [1e3 * (hi - r.rd)]],
                        fmt="*", color="C3", ms=9, capsize=3, label=f"{r.model}: answer")
        ax.set_title(res.test_ids[i], fontsize=9)
        ax.set_xlim(left=-0.2)
        ax.set_xlabel("d_p [mm]", fontsize=8)
        ax.set_ylabel("R_d [mm]", fontsize=8)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle("R_d against the particle spacing; " + _title(results), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _title(results) -> str:
    """What was fitted, how, against what, and where H is measured from."""
    if not results:
        return ""
    r = results[0]
    ref = "against log-law RECONSTRUCTIONS" if r.profile.reconstructed else "against measured"
    return (f"{r.model} model, {r.method}, loss {r.loss}, {ref}; datum {r.profile.datum.reference}"
            + (f" - {1e3 * r.profile.datum.offset:g} mm" if r.profile.datum.offset else ""))


def study_figures(results, study, out_dir) -> list[str]:
    """All the figures of a calibration in out_dir; returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    j = lambda name: os.path.join(out_dir, name)  # noqa: E731
    paths = [calibrated_profiles(results, j("calibrated_profiles.png")),
             sweep_curves(results, j("sweep_curves.png"))]
    if len(results) > 1:
        paths += [rd_over_h_vs_depth(results, study, j("rd_over_h_vs_depth.png")),
                  rd_over_h_vs_ustar(results, study, j("rd_over_h_vs_ustar.png")),
                  rd_shear_vs_ustar(results, study, j("rd_shear_vs_ustar.png"))]
    return paths


def law_validation(rows, path, *, title: str = ""):
    """law_validation.png: each test's predicted U against the measured, with its 68 % (thick)
    and 90 % (thin) predictive intervals; predicted tests filled, fitted ones open; the baseline's
    prediction as a cross."""
    fig, ax = plt.subplots(figsize=(5, 5))
    ud = np.array([r["U_data"] for r in rows])
    lo, hi = ud.min() * 0.7, ud.max() * 1.3
    ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
    ax.fill_between([lo, hi], [0.9 * lo, 0.9 * hi], [1.1 * lo, 1.1 * hi], color="0.9",
                    label="+-10 % of the measured U")
    for r in rows:
        m = MARKERS.get(r["role"], "^")
        filled = r["use"] == "predicted"
        ax.plot([r["U_data"]] * 2, [r["U_lo"], r["U_hi"]], "C0-", lw=0.8)
        ax.plot([r["U_data"]] * 2, [r["U_lo68"], r["U_hi68"]], "C0-", lw=2.5)
        ax.plot(r["U_data"], r["U_predicted"], m, color="C0", mfc="C0" if filled else "white")
        if np.isfinite(r.get("U_baseline", np.nan)):
            ax.plot(r["U_data"], r["U_baseline"], "x", color="C3", ms=5)
        ax.annotate(r["test_id"], (r["U_data"], r["U_predicted"]), fontsize=6,
                    xytext=(3, -3), textcoords="offset points")
    ax.plot([], [], "o", color="C0", label="law (filled: not fitted to this test)")
    ax.plot([], [], "x", color="C3", label="Ferguson baseline")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("measured U [m/s]")
    ax.set_ylabel("predicted U [m/s] (bars: 68 % and 90 % intervals)")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def law_residuals(rows, path, *, title: str = ""):
    """law_residuals.png: each test's U error (predicted over measured, less 1) with its 90 %
    interval, against the relative submergence H / d_s and against S0."""
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4), sharey=True)
    err = np.array([r["U_error"] for r in rows])
    lo = np.array([r["U_lo"] / r["U_data"] - 1 for r in rows])
    hi = np.array([r["U_hi"] / r["U_data"] - 1 for r in rows])
    x_sub = np.array([r["H"] / r["d_s"] for r in rows])
    for ax, x, label in ((axes[0], x_sub, "H / d_s"),
                         (axes[1], np.array([r["S0"] for r in rows]), "S0")):
        ax.axhline(0, color="k", lw=0.8)
        ax.vlines(x, lo, hi, color="C0", lw=0.8)
        for xi, e, r in zip(x, err, rows, strict=True):
            ax.plot(xi, e, MARKERS.get(r["role"], "^"), color="C0",
                    mfc="C0" if r["use"] == "predicted" else "white")
            ax.annotate(r["test_id"], (xi, e), fontsize=6, xytext=(3, 2),
                        textcoords="offset points")
        ax.set_xlabel(label)
    axes[0].set_ylabel("U_predicted / U_data - 1 (bars: 90 % interval)")
    fig.suptitle(title, fontsize=8)
    return _save(fig, path)
