"""How far gradients through the particle solver stay useful: autodiff vs finite differences of a
time-averaged velocity loss, as the rollout grows.

    python benchmarks/gradient_horizon.py --steps 30,90,300,900,3000 --dp 0.004

The loss is the time average, over the rollout, of the depth-mean velocity of a small channel
started from its lattice-column steady profile (so that the rollout is near the flow it would be
calibrated on). For each length the script reports the reverse-mode gradient with respect to R_d
(with one `jax.checkpoint` per sub-block to bound memory), central finite differences at two step
sizes (their spread is the finite-difference noise), the relative error, and the wall time.
Writes gradient_horizon.csv and gradient_horizon.png under --out.
"""

from __future__ import annotations

import argparse
import csv
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from jaxsph.integrate import init_carry, make_chunk  # noqa: E402
from jaxsph.runner import ChannelSpec, initial_velocity  # noqa: E402
from jaxsph.scenes import channel  # noqa: E402
from jaxsph.state import FLUID  # noqa: E402


def make_loss(scene, n_steps):
    """Loss over n_steps (rounded to whole blocks): one compiled 30-step block, called in a Python
    loop, so every rollout length reuses one compilation (forward and reverse)."""
    cfg = scene.cfg
    blocks = max(1, n_steps // cfg.shepard_every)
    chunk = jax.jit(make_chunk(cfg, 1, observer=_MeanU(), remat=True))

    def loss(rd):
        params = scene.params._replace(rd=rd)
        carry = init_carry(scene.state, scene.tags, params, 1e9, observer=_MeanU())
        for _ in range(blocks):
            carry = chunk(carry, params)
        return carry.accum["sum"] / carry.accum["time"]

    return loss, blocks * cfg.shepard_every


class _MeanU:
    """dt-weighted sum of the depth-mean velocity (hashable, all instances equal)."""

    def __hash__(self):
        return 1

    def __eq__(self, other):
        return isinstance(other, _MeanU)

    def init(self, state, tags, params):
        z = jnp.zeros((), state.rho.dtype)
        return {"sum": z, "time": z}

    def update(self, acc, state, tags, params, rates, dt, t_left):
        fluid = (tags.kind == FLUID) & tags.active
        ubar = jnp.sum(jnp.where(fluid, state.vel[:, 0], 0.0)) / jnp.sum(fluid)
        return {"sum": acc["sum"] + dt * ubar, "time": acc["time"] + dt}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test", default="S004H40")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--rd", type=float, default=0.011)
    ap.add_argument("--steps", default="30,90,300,900,3000")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    spec = ChannelSpec.from_case(args.test, rd=args.rd)
    vel = initial_velocity(spec, "column", dp=args.dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    scene = channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=args.dp, velocity=vel)
    rows = []
    for n in [int(v) for v in args.steps.split(",")]:
        loss, n_real = make_loss(scene, n)
        rd = jnp.asarray(args.rd)
        t0 = time.perf_counter()
        g = float(jax.grad(loss)(rd))
        t_grad = time.perf_counter() - t0
        fds = []
        for eps in (1e-6, 1e-5):
            fds.append(float((loss(rd + eps) - loss(rd - eps)) / (2 * eps)))
        fd = fds[0]
        row = {"steps": n_real, "grad": g, "fd_1e-6": fds[0], "fd_1e-5": fds[1],
               "rel_error": abs(g - fd) / max(abs(fd), 1e-30),
               "fd_noise": abs(fds[0] - fds[1]) / max(abs(fd), 1e-30),
               "grad_wall_s": t_grad}
        rows.append(row)
        print(row, flush=True)
    with open(os.path.join(args.out, "gradient_horizon.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    s = [r["steps"] for r in rows]
    ax[0].loglog(s, [r["rel_error"] for r in rows], "o-", label="|AD - FD| / |FD|")
    ax[0].loglog(s, [r["fd_noise"] for r in rows], "s--", label="FD spread (eps 1e-6 vs 1e-5)")
    ax[0].set_xlabel("rollout length [steps]")
    ax[0].legend()
    ax[1].semilogx(s, [abs(r["grad"]) for r in rows], "o-", label="|dL/dR_d| (AD)")
    ax[1].semilogx(s, [abs(r["fd_1e-6"]) for r in rows], "s--", label="|dL/dR_d| (FD)")
    ax[1].set_xlabel("rollout length [steps]")
    ax[1].legend()
    fig.savefig(os.path.join(args.out, "gradient_horizon.png"), dpi=120, bbox_inches="tight")


if __name__ == "__main__":
    main()
