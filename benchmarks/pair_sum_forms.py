"""Micro-benchmark of the ways XLA can compute ten neighbour sums of one pass over [K, N] pairs.

Run by hand (not part of the test suite); on one core with `taskset -c 0`:

    python benchmarks/pair_sum_forms.py
    taskset -c 0 python benchmarks/pair_sum_forms.py --n 10000

A stand-in pass: five per-particle arrays gathered through a [24, N] neighbour index of nearby
slots (as in cell order), a cubic-like kernel factor on |r|, and ten products summed over the
neighbours (the first pass of the consistent scheme has ten). Each form is compiled once and
timed in turn, `--rounds` times; min and median per call are printed.

Forms:
- products: each sum a product with ones, its operand materialised (rates.pair_sum);
- fused: one variadic reduction of all ten (rates.pair_sums), jnp indexing;
- fused-unchecked: the same with gathers that skip the index checks (neighbors.take);
- pregathered: the fused reduction fed with gathers made beforehand (no gathers inside);
- packed-gather: the five arrays gathered as one [N, 5] table, products with ones;
- one-product: the ten pair arrays concatenated and summed by one product with ones.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.neighbors import take
from jaxsph.physics.rates import pair_sums

K = 24


def terms(xa, za, ua, wa, xb, zb, ub, wb, vb):
    rx, rz = xa - xb, za - zb
    r2 = rx * rx + rz * rz
    valid = r2 < 4.0
    r = jnp.sqrt(jnp.where(valid, r2, 1.0))
    f = jnp.where(valid, (1 - r / 2) ** 3 * 1.7, 0.0)
    du, dw = ub - ua, wb - wa
    g = vb * f
    gx, gz = g * rx, g * rz
    return [du * gx, du * gz, dw * gx, dw * gz, -g * rx * rx, -g * rx * rz, -g * rz * rz, gx, gz,
            g * (du - rz)]


def ones(a):
    return jnp.ones(a.shape[0], a.dtype) @ a


def fused_sums(ts):
    return pair_sums(*ts)


def form_products(x, z, u, w, v, j):
    return jnp.stack([ones(t) for t in terms(x, z, u, w, x[j], z[j], u[j], w[j], v[j])])


def form_fused(x, z, u, w, v, j):
    return jnp.stack(fused_sums(terms(x, z, u, w, x[j], z[j], u[j], w[j], v[j])))


def form_fused_unchecked(x, z, u, w, v, j):
    g = [take(a, j) for a in (x, z, u, w, v)]
    return jnp.stack(fused_sums(terms(x, z, u, w, *g)))


def gather_all(x, z, u, w, v, j):
    return jnp.stack([take(a, j) for a in (x, z, u, w, v)])


def form_pregathered(x, z, u, w, v, g):
    return jnp.stack(fused_sums(terms(x, z, u, w, g[0], g[1], g[2], g[3], g[4])))


def form_packed_gather(x, z, u, w, v, j):
    g = jnp.stack([x, z, u, w, v], -1)[j]
    return jnp.stack([ones(t) for t in terms(x, z, u, w, *(g[..., c] for c in range(5)))])


def form_one_product(x, z, u, w, v, j):
    ts = terms(x, z, u, w, x[j], z[j], u[j], w[j], v[j])
    return ones(jnp.stack(ts, 1).reshape(K, -1)).reshape(len(ts), -1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args(argv)
    n = args.n
    rng = np.random.default_rng(0)
    j = jnp.asarray(np.clip(np.arange(n)[None, :] + rng.integers(-60, 60, (K, n)), 0, n - 1),
                    jnp.int32)
    x = jnp.asarray(np.arange(n) * 1e-3 + rng.random(n) * 1e-4, jnp.float32)
    z, u, w = (jnp.asarray(rng.random(n), jnp.float32) for _ in range(3))
    v = jnp.asarray(1 + rng.random(n), jnp.float32)
    args_j = (x, z, u, w, v, j)
    pre = jax.block_until_ready(jax.jit(gather_all)(*args_j))
    forms = {
        "products": (jax.jit(form_products), args_j),
        "fused": (jax.jit(form_fused), args_j),
        "fused-unchecked": (jax.jit(form_fused_unchecked), args_j),
        "pregathered": (jax.jit(form_pregathered), (x, z, u, w, v, pre)),
        "packed-gather": (jax.jit(form_packed_gather), args_j),
        "one-product": (jax.jit(form_one_product), args_j),
    }
    ref = forms["products"][0](*args_j)
    times = {}
    for name, (fn, a) in forms.items():
        err = float(jnp.max(jnp.abs(fn(*a) - ref)) / jnp.max(jnp.abs(ref)))
        assert err < 1e-5, (name, err)
        times[name] = []
    for _ in range(args.rounds):
        for name, (fn, a) in forms.items():
            t0 = time.perf_counter()
            for _ in range(10):
                r = fn(*a)
            jax.block_until_ready(r)
            times[name].append((time.perf_counter() - t0) / 10)
    print(f"N = {n}, K = {K}, ten sums; {jax.devices()[0]}")
    base = np.array(times["products"])
    for name, t in times.items():
        t = np.array(t) * 1e3
        print(f"{name:16s} min {t.min():.3f} ms  median {np.median(t):.3f} ms  "
              f"median ratio to products {np.median(t / base / 1e3):.2f}")


if __name__ == "__main__":
    main()
