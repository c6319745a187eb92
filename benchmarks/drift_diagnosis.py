"""Why the 2D channel slows down away from the lattice column's steady state.

    python benchmarks/drift_diagnosis.py --test S002H60 --dp 0.005 --time 10 --window 2

The 2D periodic channel starts from the lattice column's steady profile (at the same d_p and
R_d), which is the steady state of the same SPH sums on a frozen lattice. For each successive
window of --window seconds it records the depth-mean velocity, the eddy viscosity nu_t and the
velocity gradient du/dz averaged over the mid-depth (0.2 < z/H < 0.8), and how far the particles
have left their lattice rows (mean |z - nearest row| / dz of the fluid particles: 0 on the
lattice, 0.25 for uniformly scattered elevations). The column's own nu_t and du/dz over the same
band are printed for comparison. Writes drift_<test>.csv under --out.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from common import write_rows  # benchmarks/common.py

from jaxsph import columns, diagnostics
from jaxsph.cases import calibrated_rd
from jaxsph.diagnostics import ProfileObserver
from jaxsph.runner import ChannelSpec, initial_velocity
from jaxsph.scenes import channel
from jaxsph.simulate import simulate
from jaxsph.state import FLUID, make_params


def band_mean(z, v, depth, lo=0.2, hi=0.8):
    sel = (z > lo * depth) & (z < hi * depth) & np.isfinite(v)
    return float(np.mean(v[sel]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test", default="S002H60")
    ap.add_argument("--dp", type=float, default=0.005)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--window", type=float, default=2.0)
    ap.add_argument("--length", type=float, default=2.0, help="L / H")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    spec = ChannelSpec.from_case(args.test, rd=calibrated_rd(args.test))
    h = spec.depth
    vel = initial_velocity(spec, "column", dp=args.dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    scene = channel(depth=h, slope=spec.slope, rd=spec.rd, dp=args.dp, length=args.length * h,
                    velocity=vel, scheme="k17")  # the reference scheme's drift
    params = make_params(rd=spec.rd, slope=spec.slope, depth=h, length=4 * h, mass=1.0,
                         sphere_diameter=0.024)
    col = columns.steady_profile(params, columns.ColumnConfig(model="lattice", dp=args.dp))
    m = np.asarray(col.mask)
    zc, dudz_c, tau_c = (np.asarray(a)[m] for a in (col.z, col.dudz, col.tau))
    nu_c = band_mean(zc, tau_c / np.where(np.abs(dudz_c) > 0, dudz_c, np.nan), h)
    dudz_col = band_mean(zc, dudz_c, h)
    print(f"lattice column: U = {float(columns.depth_mean_velocity(col)):.4f} m/s, mid-depth"
          f" nu_t = {nu_c:.3e} m^2/s, du/dz = {dudz_col:.3f} 1/s")
    n_rows = int(round(h / args.dp))
    dz = h / n_rows
    obs = ProfileObserver(n_bins=int(round(1.05 * h / args.dp)), window=args.window)
    carry, t, rows = None, 0.0, []
    fluid = np.asarray(scene.tags.kind) == FLUID
    while t < args.time - 1e-9:
        res = simulate(scene, duration=args.window, observer=obs, carry=carry, time_offset=t,
                       blocks_per_chunk=8)
        t = float(res.time)
        prof = diagnostics.profiles(res.accum, scene.params, obs)
        z = np.asarray(res.state.pos)[fluid, 1]
        off = np.abs(z / dz - np.round(z / dz)).mean()
        ubar = float(np.mean(np.asarray(res.state.vel)[fluid, 0]))
        row = {"t_end": t, "U": ubar, "nu_t_mid": band_mean(prof["z"], prof["nu_t"], h),
               "dudz_mid": band_mean(prof["z"], prof["dudz"], h), "row_offset": float(off),
               "nu_t_column": nu_c, "dudz_column": dudz_col, "status": int(res.flags)}
        rows.append(row)
        print(row, flush=True)
        carry = res_carry(res, obs, scene)
    print("wrote", write_rows(os.path.join(args.out, f"drift_{args.test}.csv"), rows))


def res_carry(res, obs, scene):
    """The carry to continue from, with a fresh accumulator for the next window."""
    from jaxsph.runner import _final_carry

    carry = _final_carry(res)
    return carry._replace(accum=obs.init(res.state, res.tags, scene.params))


if __name__ == "__main__":
    main()
