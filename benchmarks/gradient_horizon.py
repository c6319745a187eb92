"""How far gradients through the particle solver stay useful: autodiff vs finite differences of a
time-averaged velocity loss, as the rollout grows.

    python benchmarks/gradient_horizon.py --steps 10,30,100,300,1000,3000,10000 --dp 0.004

The loss is the time average, over the rollout, of the depth-mean velocity of a small periodic
channel started from its lattice-column steady profile (so that the rollout is near the flow it
would be calibrated on). For each length the script reports:

- the reverse-mode gradient dL/dR_d (AD), each 10-step sub-block under `jax.checkpoint`, so the
  stored carries grow as steps / 10 (one extra forward pass); its wall time, the memory it holds
  between the forward and the reverse pass (`residual_mib`: the bytes of JAX's live arrays, exact)
  and the process's resident set above the level before the call, sampled every 5 ms
  (`grad_peak_rss_mib`: noisy, the allocator reuses freed memory);
- central finite differences at eps = 1e-6 and 1e-5 m (`--eps`, the first two are compared) and
  at a coarse eps = 1e-3 m (the scale a sweep resolves: the slope of the loss that a calibration
  can use, which a chaotic flow's tiny-eps differences no longer give);
- rel_error = |AD - FD(1e-6)| / |FD(1e-6)|, fd_spread = |FD(1e-6) - FD(1e-5)| / |FD(1e-6)|
  (where the loss stops being differentiable at the eps scale, the spread says so);
- the lattice column's implicit gradient of its steady depth-mean velocity at the same R_d
  (`jaxsph.columns`), a second reference for the sign (the rollout sees only the start of the
  slow-down, so its magnitude is much smaller, growing with the rollout length);
- the status bits of all the runs (capacity overflows are grown and the length rerun, so that
  the AD and FD runs of one length share one configuration).

Lengths below 30 steps (one Shepard block) run a chunk of that many steps whose Shepard filter
falls after its last observation, so that the loss is that of the first steps of a longer run.
Longer lengths are rounded down to whole 30-step blocks. One compiled block (forward and reverse)
serves every length. Writes gradient_horizon.csv and gradient_horizon.png under --out.
"""

from __future__ import annotations

import argparse
import functools
import os
import resource
import threading
import time
import types

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import write_rows  # noqa: E402  (benchmarks/common.py)

from jaxsph import columns, status  # noqa: E402
from jaxsph.diagnostics import MeanVelocityObserver  # noqa: E402
from jaxsph.integrate import init_carry, make_chunk  # noqa: E402
from jaxsph.runner import ChannelSpec, initial_velocity  # noqa: E402
from jaxsph.scenes import channel  # noqa: E402
from jaxsph.simulate import grow  # noqa: E402
from jaxsph.state import FLUID, make_params  # noqa: E402


@functools.lru_cache(maxsize=8)
def _block(cfg):
    return jax.jit(make_chunk(cfg, 1, observer=MeanVelocityObserver(), remat=True))


def rollout_plan(cfg, n_steps: int):
    """(block config, blocks, steps): whole 30-step blocks, or one shorter block below 30."""
    if n_steps < cfg.shepard_every:
        m = max(cfg.rebuild_every, n_steps - n_steps % cfg.rebuild_every)
        return cfg.replace(shepard_every=m), 1, m
    blocks = n_steps // cfg.shepard_every
    return cfg, blocks, blocks * cfg.shepard_every


def make_loss(scene, cfg, n_steps):
    """loss(rd) -> (L, (flags, max_count, max_cell)) over n_steps (see `rollout_plan`): one
    compiled block called in a Python loop, so every rollout length reuses one compilation."""
    bcfg, blocks, n_real = rollout_plan(cfg, n_steps)
    chunk = _block(bcfg)

    def loss(rd):
        params = scene.params._replace(rd=rd)
        carry = init_carry(scene.state, scene.tags, params, 1e9,
                           observer=MeanVelocityObserver())
        mc = mx = jnp.zeros((), jnp.int32)
        for _ in range(blocks):
            carry = chunk(carry, params)
            mc, mx = jnp.maximum(mc, carry.max_count), jnp.maximum(mx, carry.max_cell)
        return carry.accum["sum"] / carry.accum["time"], (carry.flags, mc, mx)

    return loss, n_real


def _rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def peak_rss_during(fn):
    """(fn(), peak resident set above the level before the call [bytes]), sampled every 5 ms."""
    base = _rss()
    peak = [base]
    done = threading.Event()

    def watch():
        while not done.wait(0.005):
            peak[0] = max(peak[0], _rss())

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        out = fn()
    finally:
        done.set()
        t.join()
    return out, max(peak[0], _rss()) - base


def _vjp(loss, rd):
    """(L, aux, dL/drd, bytes of the arrays held between the forward and the reverse pass)."""
    base = sum(a.nbytes for a in jax.live_arrays())
    value, pullback, aux = jax.vjp(loss, rd, has_aux=True)
    jax.block_until_ready(value)
    held = sum(a.nbytes for a in jax.live_arrays()) - base
    (g,) = pullback(jnp.ones_like(value))
    return value, aux, jax.block_until_ready(g), held


def column_gradient(spec, dp, turbulence):
    """d U / d R_d of the lattice column's steady depth-mean velocity (implicit gradient)."""
    cfg = columns.ColumnConfig(model="lattice", dp=dp, turbulence=turbulence)

    def ubar(rd):
        params = make_params(rd=rd, slope=spec.slope, depth=spec.depth, length=4 * spec.depth,
                             mass=1.0, sphere_diameter=0.024)
        return columns.depth_mean_velocity(columns.steady_profile(params, cfg))

    return float(jax.grad(ubar)(jnp.asarray(spec.rd)))


def measure(scene, cfg, n, rd, eps_list):
    """One rollout length: AD gradient, FDs, flags; grows the capacity and reruns on overflow."""
    for _ in range(6):
        loss, n_real = make_loss(scene, cfg, n)
        rd0 = jnp.asarray(rd)
        # compile the block's forward and reverse passes on a short rollout (not timed): the
        # first blocks' carries have tangents in fewer fields, each pattern its own program
        # (a 90-step rollout still compiled after a two-block warm-up), so warm up on five
        warm, _ = make_loss(scene, cfg, min(n, 5 * cfg.shepard_every))
        _vjp(warm, rd0)
        t0 = time.perf_counter()
        (value, aux, g, held), mem = peak_rss_during(functools.partial(_vjp, loss, rd0))
        t_grad = time.perf_counter() - t0
        flags = int(aux[0])
        mc, mx = int(aux[1]), int(aux[2])
        t0 = time.perf_counter()
        fds = []
        for eps in eps_list:
            (lp, ap), (lm, am) = loss(rd0 + eps), loss(rd0 - eps)
            flags |= int(ap[0]) | int(am[0])
            mc, mx = max(mc, int(ap[1]), int(am[1])), max(mx, int(ap[2]), int(am[2]))
            fds.append(float((lp - lm) / (2 * eps)))
        t_fd = time.perf_counter() - t0
        cap = flags & status.CAPACITY
        if not cap:
            return cfg, n_real, float(value), float(g), fds, flags, t_grad, t_fd, mem, held
        print(f"  {n_real} steps: {status.describe(cap)}; growing and rerunning", flush=True)
        cfg = grow(cfg, types.SimpleNamespace(max_count=mc, max_cell=mx), cap)
    raise RuntimeError(f"capacity still short after 6 regrowths: {status.describe(cap)}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test", default="S004H40")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--rd", type=float, default=0.011)
    ap.add_argument("--length", type=float, default=None, help="channel length [m] (4 H)")
    ap.add_argument("--steps", default="10,30,100,300,1000,3000,10000")
    ap.add_argument("--eps", default="1e-6,1e-5,1e-3", help="FD step sizes [m]; first two compared")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    eps_list = [float(e) for e in args.eps.split(",")]
    turbulence = "mixing-length"
    spec = ChannelSpec.from_case(args.test, rd=args.rd)
    vel = initial_velocity(spec, "column", dp=args.dp, sphere_diameter=0.024,
                           turbulence=turbulence)
    scene = channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=args.dp, velocity=vel,
                    length=args.length, scheme="k17")  # (as measured in its CSV)
    n_fluid = int(np.sum(np.asarray(scene.tags.kind) == FLUID))
    print(f"{args.test}: H = {spec.depth} m, d_p = {args.dp} m, {scene.cfg.capacity} particles"
          f" ({n_fluid} fluid), R_d = {args.rd} m", flush=True)
    g_col = column_gradient(spec, args.dp, turbulence)
    cfg = scene.cfg
    rows = []
    for n in [int(v) for v in args.steps.split(",")]:
        cfg, n_real, value, g, fds, flags, t_grad, t_fd, mem, held = measure(scene, cfg, n,
                                                                             args.rd, eps_list)
        fd = fds[0]
        row = {"steps": n_real, "particles": scene.cfg.capacity, "loss": value, "grad_ad": g}
        row.update({f"fd_{e:g}": v for e, v in zip(eps_list, fds, strict=True)})
        row.update({
            "rel_error": abs(g - fd) / max(abs(fd), 1e-300),
            "fd_spread": abs(fds[0] - fds[1]) / max(abs(fd), 1e-300),
            "grad_column": g_col, "ad_over_column": g / g_col,
            "flags": status.describe(flags) if flags else "ok",
            "grad_wall_s": t_grad, "fd_wall_s": t_fd, "residual_mib": held / 2**20,
            "grad_peak_rss_mib": mem / 2**20,
            "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        })
        rows.append(row)
        print({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()},
              flush=True)
    write_rows(os.path.join(args.out, "gradient_horizon.csv"), rows)
    plot(rows, eps_list, os.path.join(args.out, "gradient_horizon.png"),
         title=f"{args.test}, d_p = {args.dp * 1e3:g} mm, {scene.cfg.capacity} particles,"
               f" R_d = {args.rd * 1e3:g} mm, float64")


def plot(rows, eps_list, path, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    s = [r["steps"] for r in rows]
    e0, e1 = (f"{e:g}" for e in eps_list[:2])
    ax[0].loglog(s, [r["rel_error"] for r in rows], "o-", label=f"|AD - FD| / |FD|, eps {e0}")
    ax[0].loglog(s, [r["fd_spread"] for r in rows], "s--", label=f"FD spread (eps {e0} vs {e1})")
    ax[0].axhline(0.1, color="0.6", lw=0.8, ls=":", label="10 %")
    ax[0].set_xlabel("rollout length [steps]")
    ax[0].set_ylabel("relative difference")
    ax[0].legend(fontsize=8)
    ax[1].loglog(s, [abs(r["grad_ad"]) for r in rows], "o-", label="|dL/dR_d| AD")
    for e in eps_list:
        ax[1].loglog(s, [abs(r[f"fd_{e:g}"]) for r in rows], "s--", ms=4,
                     label=f"|dL/dR_d| FD, eps {e:g} m")
    ax[1].axhline(abs(rows[0]["grad_column"]), color="0.4", lw=0.8, ls=":",
                  label="|dU/dR_d| lattice column (steady)")
    ax[1].set_xlabel("rollout length [steps]")
    ax[1].set_ylabel("[1/s]")
    ax[1].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120, bbox_inches="tight")


if __name__ == "__main__":
    main()
