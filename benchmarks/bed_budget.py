"""Where the weight of the water goes near the bed (issue 13's diagnosis of the near-bed drift).

    python benchmarks/bed_budget.py S004H40 --time 24 --set bed_density=dynamic
    python benchmarks/bed_budget.py S004H40 --time 24                    # the default bed

A flume test at the shipped R_d, periodic, L = 2H, leapfrog C = 1, from the lattice column's
steady profile. Every `--every` simulated seconds it takes the momentum budget of the fluid above
four planes (below the first fluid row, i.e. the fluid's contact with the bed; above the first
row; above the second; mid-depth: `physics.rates.layer_shear_stress`) and prints, averaged over
`--average` samples, each term's share of the weight of that fluid along the slope: pressure,
SPS, laminar viscosity and the roughness drag inside the layer. In a steady uniform flow the
shares at each plane sum to 1 (the Reynolds stress of the particles' motion aside).
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

TERMS = ("pressure", "sps", "laminar", "drag")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--time", type=float, default=24.0)
    ap.add_argument("--every", type=float, default=0.2, help="simulated s between samples")
    ap.add_argument("--average", type=int, default=10, help="samples per printed line")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                    help="Config overrides, e.g. bed_density=dynamic")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from consistency import _overrides  # benchmarks/consistency.py

    import jaxsph
    from jaxsph import ghosts
    from jaxsph.cases import calibrated_rd
    from jaxsph.physics.rates import layer_shear_stress
    from jaxsph.runner import ChannelSpec, initial_velocity
    from jaxsph.state import FLUID

    spec = ChannelSpec.from_case(args.case, rd=calibrated_rd(args.case))
    vel = initial_velocity(spec, "column", dp=args.dp, sphere_diameter=0.024,
                           turbulence="mixing-length")
    scene = jaxsph.channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=args.dp,
                           length=2 * spec.depth, velocity=vel, integrator="leapfrog", cfl=1.0,
                           **_overrides(args.set))
    dz = spec.depth / round(spec.depth / args.dp)
    planes = np.array([0.5 * dz, 1.5 * dz, 2.5 * dz, 0.5 * spec.depth])
    budget = jax.jit(layer_shear_stress, static_argnums=4)
    build = jax.jit(ghosts.build, static_argnums=3)
    print(f"{args.case}, d_p = {args.dp * 1e3:g} mm, bed_density = {scene.cfg.bed_density}"
          f" ({'extrapolated' if scene.cfg.bed_extrapolated else 'dynamic'}); planes z ="
          f" {', '.join(f'{1e3 * p:.1f}' for p in planes)} mm; shares of the weight above")
    samples = []

    def on_chunk(info):
        c, cfg = info["carry"], info["cfg"]
        fluid = (np.asarray(c.tags.kind) == FLUID) & np.asarray(c.tags.active)
        b = budget(c.state, c.tags, build(c.state.pos, c.tags, scene.params, cfg), scene.params,
                   cfg, planes)
        w = np.asarray(b["weight_above"])
        z, u = np.asarray(c.state.pos)[fluid, 1], np.asarray(c.state.vel)[fluid, 0]
        samples.append([u.mean(), u[z < 1.5 * dz].mean()]
                       + [float(x) for k in TERMS for x in np.asarray(b[k]) / w])
        if len(samples) == args.average:
            m = np.mean(samples, 0)
            samples.clear()
            shares = " | ".join(f"{k} " + " ".join(f"{x:6.3f}" for x in m[2 + 4 * i:6 + 4 * i])
                                for i, k in enumerate(TERMS))
            total = sum(m[2 + 4 * i] for i in range(4))
            print(f"t <= {float(info['time']):6.1f} s  U {m[0]:.4f}  first row {m[1]:.4f} m/s |"
                  f" {shares} | sum at the bed {total:.3f}", flush=True)

    dt = 1.2 * args.dp / 16.5  # the leapfrog's step at C = 1, about
    blocks = max(1, int(round(args.every / dt / scene.cfg.shepard_every)))
    jaxsph.simulate(scene, duration=args.time, blocks_per_chunk=blocks, callback=on_chunk)


if __name__ == "__main__":
    main()
