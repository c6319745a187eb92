"""The pair machinery of the rate passes: a neighbour list's pair geometry, the neighbour sums of
pair arrays as one fused reduction, and the evaluation of a pass over tiles of its targets.

A pass over the pairs (`physics.rates`) is one function of a tile of targets: it computes the
tile's pair geometry (`pair_geometry_of`), builds its pair arrays [K, n] (neighbour-major: the sums
over neighbours run along the leading axis) from gathers of per-slot arrays (`Pairs.of`), and sums
them all in one `pair_sums`, which XLA compiles into one loop over the pairs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxsph import kernels
from jaxsph.neighbors import NeighborList, minimum_image, take
from jaxsph.state import Config


class Pairs(NamedTuple):
    """Pair geometry of one evaluation, neighbour-major [K, N] each (the sums over neighbours run
    along the leading axis, so the particle axis stays contiguous and vectorises); invalid pairs
    have f = 0, which zeroes every pair term."""

    j: jax.Array  # neighbour index, clamped into range
    rx: jax.Array  # x_a - x_b (minimum image)
    rz: jax.Array  # z_a - z_b
    r2: jax.Array  # |r_ab|^2
    f: jax.Array  # F_ab, grad_a W_ab = F_ab r_ab; zero outside the support or for padding
    valid: jax.Array  # bool, a real neighbour within the kernel support

    def of(self, a):
        """a_b [K, N] of a per-slot array a [N + G] (`take`)."""
        return take(a, self.j)


def pair_sum(x):
    """sum_b x_ab of a pair array [K, N]: the sum over its neighbour axis, as a matrix-vector
    product with ones. jnp.sum(x, 0), a reduction over the leading axis, is 20 times slower on
    the CPU once N exceeds about 2 x 10^4 (measured: 7 ns against 0.35 ns per pair at
    N = 4 x 10^4, benchmarks/step_throughput.py), and a tree of row additions makes XLA fuse and
    recompute whole pair expressions inside each sum (a predictor-corrector step 9 times slower
    at N = 10^4). Used for the tangents of `pair_sums`."""
    return jnp.ones(x.shape[0], x.dtype) @ x


def _fused_sums(xs):
    zeros = tuple(jnp.zeros((), x.dtype) for x in xs)

    def add(a, b):
        return tuple(p + q for p, q in zip(a, b, strict=True))

    return lax.reduce(tuple(xs), zeros, add, (0,))


@jax.custom_jvp
def pair_sums(*xs):
    """(sum_b x_ab for x in xs): the neighbour sums of several pair arrays [K, N] as one
    variadic reduction, which XLA compiles into a single loop that computes every pair array
    from its inputs (gathers included) and accumulates all the sums, so that no pair array is
    written to memory. Each `pair_sum` instead materialises its operand, and the gathers its
    operands share, as [K, N] arrays (measured on this project's CPU: ten sums of one pass over
    2.4 x 10^5 pairs 0.69 to 0.87 of the products' time, benchmarks/pair_sum_forms.py; a whole
    predictor-corrector step 0.69 to 0.90, benchmarks/pair_kernels.py). The tangents are
    summed by `pair_sum`, since a generic reduction has no transpose (reverse-mode gradients
    then run through its products with ones)."""
    return _fused_sums(xs)


@pair_sums.defjvp
def _pair_sums_jvp(primals, tangents):
    return pair_sums(*primals), tuple(pair_sum(t) for t in tangents)


def materialised(x):
    """x [M, ...], computed and stored before the pass that gathers it. XLA otherwise fuses a
    neighbour-slot array's expression into the pair loop that gathers it; a concatenation (the
    ghosts' copies of their sources) then puts a branch and a second gather into every pair's
    arithmetic (measured on this project's CPU, benchmarks/diagnostics/step_terms.py
    --gathers: a three-sum pair loop over 2.4 x 10^5 pairs 1.8 to 2 times as long gathering
    from a concatenation as from a stored array). A scatter is not fused into its consumers;
    `lax.optimization_barrier` does not keep XLA's CPU compiler from fusing (measured: as slow
    as the concatenation). A pair array [K, n] made so is computed by an elementwise loop, which
    XLA's CPU code vectorises, where inside the fused reduction (`pair_sums`) the same
    arithmetic runs as scalar code (the pair eddy viscosity: 1.3 against 7.0 ns per pair,
    benchmarks/diagnostics/step_terms.py --closure). The values are x's, bit for bit."""
    return jnp.zeros_like(x).at[jnp.arange(x.shape[0])].set(x, unique_indices=True,
                                                           indices_are_sorted=True)


def pair_geometry(pos, nbrs: NeighborList, length, cfg: Config, pos_nb=None) -> Pairs:
    """Pair geometry of the list's targets `pos` [N, 2]; their neighbours' indices run over
    `pos_nb` [N + G, 2] (the particles and their surface ghosts), by default `pos` itself."""
    return pair_geometry_of(pos, nbrs.idx, length, cfg, pos_nb)


def pair_geometry_of(pos, idx, length, cfg: Config, pos_nb=None) -> Pairs:
    """`pair_geometry` of targets `pos` [n, 2] with neighbour indices idx [K, n] (a tile of a
    list)."""
    pos_nb = pos if pos_nb is None else pos_nb
    n = pos_nb.shape[0]
    j = jnp.minimum(idx, n - 1)  # [K, n]
    x, z = pos[:, 0], pos[:, 1]
    rx = minimum_image(x - take(pos_nb[:, 0], j), length, cfg.periodic)
    rz = z - take(pos_nb[:, 1], j)
    r2 = rx * rx + rz * rz
    h = cfg.h
    valid = (idx < n) & (r2 < (kernels.SUPPORT * h) ** 2)
    r = jnp.sqrt(jnp.where(valid, r2, h * h))  # guarded: padding pairs may sit at r = 0
    f = jnp.where(valid, kernels.grad_factor(r, h), 0.0)
    return Pairs(j=j, rx=rx, rz=rz, r2=r2, f=f, valid=valid)


CPU_TILE = 8192  # largest tile of targets on the CPU (Config.tile = None)


def tile_size(cfg: Config, n: int) -> int:
    """Targets per tile of a rate evaluation of n targets (0: one tile of all).

    Config.tile, if set, is the largest tile. By default on the CPU, up to 1.5 CPU_TILE targets
    are one tile (measured: 10^4 particles run as fast in one tile as any tiling, their pair
    arrays still fit the cache), and more are split into the fewest tiles of at most CPU_TILE
    of equal size (so that padding stays below 8 slots a tile). Other backends get one tile: a
    GPU wants the whole array in one kernel.
    """
    if cfg.tile is not None:
        largest = cfg.tile
    elif jax.default_backend() == "cpu" and n > 1.5 * CPU_TILE:
        largest = CPU_TILE
    else:
        return 0
    if largest <= 0 or n <= largest:
        return 0
    count = -(-n // largest)
    return 8 * -(-n // (8 * count))


class Tiles:
    """Evaluation of per-target functions over tiles of the targets of a neighbour list.

    `map(fn, **arrays)` calls fn with a dict of the targets' arrays (leading axis the targets)
    and "idx", the [K, tile] slice of the list, for each tile in turn (`lax.map`), and joins
    the per-target outputs. The pair arrays of one tile ([K, tile] each; 8192 targets make
    0.8 MB per array) stay in the CPU's cache; for the whole list they do not beyond about 10^4
    particles, and the evaluation becomes bound by memory bandwidth (measured, leapfrog step:
    4.5 ms at 10^4 particles, 158 ms untiled against 110 ms in tiles at 1.6 x 10^5). The pair
    geometry is recomputed in each pass of a tile rather than stored for all pairs. With size 0,
    or one tile's worth of targets, fn sees all targets at once.
    """

    def __init__(self, idx, pos_nb_count: int, size: int):
        self.idx, self.n = idx, idx.shape[1]
        self.size = size if 0 < size < self.n else 0
        if self.size:
            self.count = -(-self.n // self.size)
            pad = self.count * self.size - self.n
            k = idx.shape[0]
            idx = jnp.pad(idx, ((0, 0), (0, pad)), constant_values=pos_nb_count)
            self.idx_tiles = idx.reshape(k, self.count, self.size).transpose(1, 0, 2)

    def map(self, fn, **arrays):
        if not self.size:
            return fn({**arrays, "idx": self.idx})
        pad = self.count * self.size - self.n

        def tiled(a):
            a = jnp.pad(a, [(0, pad)] + [(0, 0)] * (a.ndim - 1))
            return a.reshape((self.count, self.size) + a.shape[1:])

        xs = {k: tiled(a) for k, a in arrays.items()}
        xs["idx"] = self.idx_tiles
        out = lax.map(fn, xs)
        return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[: self.n], out)
