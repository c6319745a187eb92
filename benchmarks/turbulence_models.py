"""Smagorinsky against mixing length (the paper's Figs. 16 and 17) on S004H50, S003H70, S002H60.

    python benchmarks/turbulence_models.py --rd 0.012 --sph-time 0   # columns only (seconds)
    python benchmarks/turbulence_models.py --rd 0.012 --sph-time 2   # plus short 2D runs

With the same R_d, both eddy-viscosity models are solved with the lattice column (the particle
solver's own SPH sums on a frozen lattice) and, optionally, run in 2D from that start. Reported
per test and model: the depth-mean velocity against the measured U, the velocity MAE against the
log-law reconstruction (a reconstruction from U, not a measurement), and the turbulent shear
stress against the linear tau_0 (1 - z/H) (Eq. 22) as a ratio of depth averages over 0.2 < z/H
< 0.8. Writes turbulence_models.csv and turbulence_models.png under --out.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from common import write_rows  # benchmarks/common.py

from jaxsph import diagnostics
from jaxsph.cases import SPHERE_DIAMETER, get_case
from jaxsph.columns import ColumnConfig, steady_profile
from jaxsph.runner import ChannelSpec, run_channels
from jaxsph.state import GRAVITY, make_params

TESTS = ("S004H50", "S003H70", "S002H60")
MODELS = ("mixing-length", "smagorinsky")


def column(case, rd, dp, model):
    params = make_params(rd=rd, slope=case.slope, depth=case.depth, length=4 * case.depth,
                         mass=1.0, sphere_diameter=SPHERE_DIAMETER)
    prof = steady_profile(params, ColumnConfig(model="lattice", dp=dp, turbulence=model))
    m = np.asarray(prof.mask)
    return (np.asarray(prof.z)[m], np.asarray(prof.u)[m], np.asarray(prof.tau)[m],
            bool(prof.converged))


def score(case, z, u, tau):
    u_star = np.sqrt(GRAVITY * case.depth * case.slope)
    ks = diagnostics.log_law_reconstruction(depth=case.depth, u_star=u_star,
                                            bulk_velocity=case.bulk_velocity)
    ref = np.maximum(diagnostics.log_law(z, u_star, ks), 0.0)
    mid = (z > 0.2 * case.depth) & (z < 0.8 * case.depth)
    lin = diagnostics.linear_stress(z, depth=case.depth, slope=case.slope)
    ok = mid & np.isfinite(tau)
    return {"U_model": float(np.nanmean(u)), "U_data": case.bulk_velocity,
            "mae_u_vs_reconstruction": float(np.nanmean(np.abs(u - ref))),
            "stress_ratio_mid": float(np.mean(tau[ok]) / np.mean(lin[ok]))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rd", type=float, default=0.012)
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--sph-time", type=float, default=0.0, help="2D seconds (0: columns only)")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    rows, curves = [], {}
    for tid in TESTS:
        case = get_case(tid)
        for model in MODELS:
            z, u, tau, conv = column(case, args.rd, args.dp, model)
            rows.append({"test_id": tid, "turbulence": model, "level": "lattice column",
                         "converged": conv, **score(case, z, u, tau)})
            curves[(tid, model, "lattice")] = (z, u, tau)
            print(rows[-1], flush=True)
            if args.sph_time > 0:
                res = run_channels([ChannelSpec.from_case(tid, rd=args.rd)], dp=args.dp,
                                   duration=args.sph_time, init="column", turbulence=model,
                                   quiet=True)
                p = res["profiles"]
                zz, uu, tt = p["z"], p["u"], p["tau_xz"]
                keep = np.isfinite(uu) & (zz <= case.depth)
                rows.append({"test_id": tid, "turbulence": model,
                             "level": f"2D, {args.sph_time:g} s", "converged": True,
                             **score(case, zz[keep], uu[keep], tt[keep]),
                             "status": res["summaries"][0]["status"]})
                curves[(tid, model, "2D")] = (zz[keep], uu[keep], tt[keep])
                print(rows[-1], flush=True)
    write_rows(os.path.join(args.out, "turbulence_models.csv"), rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(TESTS), figsize=(13, 8), sharey=True)
    for j, tid in enumerate(TESTS):
        case = get_case(tid)
        u_star = np.sqrt(GRAVITY * case.depth * case.slope)
        ks = diagnostics.log_law_reconstruction(depth=case.depth, u_star=u_star,
                                                bulk_velocity=case.bulk_velocity)
        zz = np.linspace(0.01, 1, 100) * case.depth
        axes[0, j].plot(np.maximum(diagnostics.log_law(zz, u_star, ks), 0), zz / case.depth,
                        "k--", label="log law, reconstruction from measured U")
        axes[1, j].plot(diagnostics.linear_stress(zz, depth=case.depth, slope=case.slope)
                        / u_star**2, zz / case.depth, "k--", label=r"$\tau_0(1-z/H)$")
        for (t, model, level), (z, u, tau) in curves.items():
            if t != tid:
                continue
            style = "-" if level == "lattice" else "o"
            axes[0, j].plot(u, z / case.depth, style, ms=3, label=f"{model} ({level})")
            axes[1, j].plot(tau / u_star**2, z / case.depth, style, ms=3,
                            label=f"{model} ({level})")
        axes[0, j].set_title(f"{tid}, R_d = {args.rd * 1e3:g} mm")
        axes[0, j].set_xlabel("u [m/s]")
        axes[1, j].set_xlabel(r"$\tau_{xz} / (\rho u_*^2)$")
    axes[0, 0].set_ylabel("z / H")
    axes[1, 0].set_ylabel("z / H")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.savefig(os.path.join(args.out, "turbulence_models.png"), dpi=120, bbox_inches="tight")


if __name__ == "__main__":
    main()
