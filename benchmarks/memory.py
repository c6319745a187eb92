"""Peak memory per particle: a forward chunk, and a reverse-mode gradient through a rollout.

    python benchmarks/memory.py
    python benchmarks/memory.py --sizes 2000 10000 --blocks 1 4 16

The numbers are XLA's own accounting of each compiled program (`Compiled.memory_analysis()`:
arguments + outputs + temporaries), so they are exact for the program and free of the noise of
a shared machine's resident-set size; they exclude the JAX runtime itself (a few hundred MB,
independent of the particle count). Measured for the periodic channel of step_throughput.py
(H = 50 mm, d_p = 2 mm, mixing length + drag, float32):

- forward: one chunk of `blocks` x 30 predictor-corrector steps (memory does not grow with the
  chunk length: a scan keeps one carry);
- gradient: d/dR_d of the time-averaged depth-mean velocity over the same rollout, with one
  `jax.checkpoint` per sub-block of 10 steps (`make_chunk(..., remat=True)`, what the calibration
  uses) and without (every intermediate of every step kept).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
from step_throughput import make_scene  # benchmarks/, on the path when run as a script

from jaxsph.diagnostics import MeanVelocityObserver
from jaxsph.integrate import init_carry, make_chunk


def program_bytes(compiled) -> int:
    m = compiled.memory_analysis()
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


def forward_bytes(scene, blocks: int) -> int:
    carry = init_carry(scene.state, scene.tags, scene.params, 1e6)
    fn = jax.jit(make_chunk(scene.cfg, blocks))
    return program_bytes(fn.lower(carry, scene.params).compile())


def gradient_bytes(scene, blocks: int, remat: bool) -> int:
    obs = MeanVelocityObserver()
    chunk = make_chunk(scene.cfg, blocks, observer=obs, remat=remat)

    def loss(rd):
        params = scene.params._replace(rd=rd)
        carry = init_carry(scene.state, scene.tags, params, 1e6, observer=obs)
        carry = chunk(carry, params)
        return carry.accum["sum"] / carry.accum["time"]

    fn = jax.jit(jax.grad(loss))
    return program_bytes(fn.lower(scene.params.rd).compile())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 10000])
    ap.add_argument("--blocks", type=int, nargs="+", default=[1, 4, 16],
                    help="rollout lengths in blocks of 30 steps")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__}, backend {jax.default_backend()}, float "
          f"{jnp.zeros(()).dtype}; bytes per particle = (arguments + outputs + temporaries) / N")
    print(f"{'N':>7} {'steps':>6} {'forward':>10} {'grad, checkpointed':>19} "
          f"{'grad, plain':>12}   [kB per particle]")
    for target in args.sizes:
        scene = make_scene(target)
        n = scene.n_particles
        for b in args.blocks:
            fwd = forward_bytes(scene, b) / n / 1e3
            ck = gradient_bytes(scene, b, True) / n / 1e3
            plain = gradient_bytes(scene, b, False) / n / 1e3 if b <= 4 else float("nan")
            print(f"{n:>7d} {30 * b:>6d} {fwd:>10.2f} {ck:>19.2f} {plain:>12.2f}", flush=True)


if __name__ == "__main__":
    main()
