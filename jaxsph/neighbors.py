"""Dense cell-grid neighbour search, built inside jit, giving a fixed-width neighbour list.

The grid covers a fixed box with cells of side >= the list cutoff (2h + skin). Along a periodic x
the cell side is L / floor(L / cutoff), so the cells tile the period exactly and L may be a traced
parameter (changing the depth or length of a scene does not recompile). A particle's candidates
are the particles of the three grid columns around it within the cutoff in z; each column's
run holds at most `cell_capacity` particles, and the list holds at most `max_neighbors` per
particle. Both overflows are returned as bit flags (jax-md's `did_buffer_overflow` idea), never
truncated without a flag.

Construction (no quadratic work, no host round trip): sort the particles once by (column,
height in eighths of a cell), take each key's first sorted position from the prefix sum of the
keys' histogram, and stream each particle's candidate runs one rank at a time, writing those
within the cutoff to the next free row of the [K, N] list (see `build`)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsph import status
from jaxsph.state import Config


class NeighborList(NamedTuple):
    """Fixed-width neighbour list.

    Attributes:
      idx: int32 [K, N] neighbour indices, neighbour-major, padded with the sentinel N.
      ref_pos: [N, 2] positions when the list was built (for the skin check).
      flags: int32 scalar, status.CELL_OVERFLOW | status.NEIGHBOR_OVERFLOW as they occurred.
      max_count: int32 scalar, the largest neighbour count found (to size a regrown list).
      max_cell: int32 scalar, the fullest cell's count (to size a regrown grid).
      ghost_src: int32 [G] sources of the surface ghosts appended after the N particles (idx is
        then [K, N] with indices over the N + G slots, ref_pos [N + G, 2]; see ghosts.py), or
        None without ghosts.
      ghost_active: bool [G], the ghost slots in use, or None.
    """

    idx: jax.Array
    ref_pos: jax.Array
    flags: jax.Array
    max_count: jax.Array
    max_cell: jax.Array
    ghost_src: jax.Array | None = None
    ghost_active: jax.Array | None = None


def minimum_image(dx, length, periodic: bool):
    """Wraps x-separations into [-L/2, L/2] on a periodic axis."""
    if not periodic:
        return dx
    return dx - length * jnp.round(dx / length)


def cells_along_x(length, cfg: Config):
    """Number of cells used along x: for a periodic traced length L, floor(L / cutoff) (at least
    3, at most cfg.nx_cells), so that the cells tile the period; otherwise all cfg.nx_cells."""
    if not cfg.periodic:
        return jnp.asarray(cfg.nx_cells, jnp.int32)
    n = jnp.floor(length / cfg.cutoff).astype(jnp.int32)
    return jnp.clip(n, 3, cfg.nx_cells)


def take(a, j):
    """a[j] for indices j known to lie in [0, len(a)): the candidate and pair gathers, whose
    indices are clamped where they are made. jnp's default indexing also wraps negative indices
    and clamps, two selects per element (measured: one rate evaluation at 10^4 particles took
    0.59 of the earlier code's time with these gathers and the fused sums, 0.78 with the fused
    sums alone; one neighbour build 0.67)."""
    return a.at[j].get(mode="promise_in_bounds", wrap_negative_indices=False)


Z_QUANTA = 8  # sort-key quanta per cell height: z is keyed to cutoff / 8


def cell_coordinates(pos, length, cfg: Config):
    """Integer cell coordinates (ix, iz) of each particle, clamped into the grid."""
    ix, zq, nxu = _column_and_quantum(pos, length, cfg)
    return ix, zq // Z_QUANTA, nxu


def _column_and_quantum(pos, length, cfg: Config):
    """Each particle's grid column ix and its height in quanta of cutoff / Z_QUANTA (clamped)."""
    nxu = cells_along_x(length, cfg)
    x = pos[:, 0]
    if cfg.periodic:
        csx = length / nxu
        x = jnp.mod(x, length)
    else:
        csx = cfg.cutoff
        x = x - cfg.x_min
    ix = jnp.clip(jnp.floor(x / csx).astype(jnp.int32), 0, nxu - 1)
    zq = _quantum(pos[:, 1], cfg)
    return ix, zq, nxu


def _quantum(z, cfg: Config):
    top = cfg.nz_cells * Z_QUANTA - 1
    return jnp.clip(jnp.floor((z - cfg.z_min) * (Z_QUANTA / cfg.cutoff)).astype(jnp.int32), 0, top)


def stable_argsort(key, n_values: int):
    """jnp.argsort(key, stable=True) of int keys in [0, n_values), by one to three single-array
    sorts of key digits packed with the position (digit * N + i).

    XLA's CPU sort is several times faster for one array of integers than for the (key, index)
    operand pair that argsort sorts (measured: 0.36 ms against 2.4 ms at N = 12 000). A key and
    the position share one int32 when n_values * N < 2^31; otherwise the key is split into
    digits that do, and sorted least significant digit first (each pass stable, since the
    position breaks ties), an LSD radix sort.
    """
    n = key.shape[0]
    base = (2**31 - 1) // max(n, 1)  # digit values that fit beside a position
    if base < 2:
        raise ValueError(f"{n} slots are too many to sort with int32 keys")
    digits, span = 1, base
    while span < n_values:
        digits, span = digits + 1, span * base
    iota = jnp.arange(n, dtype=jnp.int32)
    order = iota
    rest = key.astype(jnp.int32)
    for d in range(digits):
        digit = rest % base if d < digits - 1 else rest
        packed = jnp.sort(digit[order] * n + iota) if d else jnp.sort(digit * n + iota)
        step = packed % n  # positions, in this digit's stable order
        order = order[step] if d else step
        rest = rest // base
    return order


def _sort_key(pos, active, length, cfg: Config):
    """int32 sort keys column * quanta + height quantum (inactive slots last), the columns and
    the number of columns in use."""
    ix, zq, nxu = _column_and_quantum(pos, length, cfg)
    nq = cfg.nz_cells * Z_QUANTA
    return jnp.where(active, ix * nq + zq, cfg.nx_cells * nq).astype(jnp.int32), ix, nxu


def _n_keys(cfg: Config) -> int:
    return cfg.nx_cells * cfg.nz_cells * Z_QUANTA + 1


def cell_order(pos, active, length, cfg: Config, first=None):
    """The permutation int32 [N] that sorts the particles by (grid column, height), inactive
    slots last: particle order[i] goes to slot i (`Config.reorder`). With `first` (bool [N]),
    those particles come before all others, each group in cell order."""
    key = _sort_key(pos, active, length, cfg)[0]
    if first is None:
        return stable_argsort(key, _n_keys(cfg))
    return stable_argsort(jnp.where(first, key, key + _n_keys(cfg)), 2 * _n_keys(cfg))


def build(pos, active, length, cfg: Config, n_targets: int | None = None) -> NeighborList:
    """Builds the neighbour list of all active particles.

    Args:
      pos: positions [N, 2].
      active: bool [N]; inactive slots neither have nor are neighbours.
      length: periodic length L (traced scalar).
      cfg: static configuration (grid shape, capacities, cutoff).
      n_targets: list only the neighbours of the first n_targets slots (all N are still
        candidates): idx is then [K, n_targets]. For surface ghosts, which are neighbours but
        need no list of their own.

    The particles are sorted once by key = (grid column, height in quanta of cutoff / 8), and
    the first sorted position of every key is the exclusive prefix sum of the keys' histogram
    (linear in N; no binary search). A particle's candidates are then three runs of the sorted
    order, one per neighbouring column, holding the particles of that column within the cutoff
    in z. The runs are streamed one candidate at a time (a scan over 3 `cfg.cell_capacity`
    candidate ranks, each step an N-vector operation): those within the cutoff are written to
    the next free row of the list. Nothing of size N x candidates is ever held, so the cost per
    particle does not grow with N (a [candidates, N] compaction scatter did: 8 ms at 10^4 and
    58 ms at 4 x 10^4 particles).
    """
    n = pos.shape[0]
    nt = n if n_targets is None else n_targets
    w_cap, k_max = cfg.cell_capacity, cfg.max_neighbors
    nq = cfg.nz_cells * Z_QUANTA

    key, ix, nxu = _sort_key(pos, active, length, cfg)
    n_keys = _n_keys(cfg)  # the last key is the inactive slots'
    order = stable_argsort(key, n_keys)
    x_sorted, z_sorted = pos[order, 0], pos[order, 1]
    hist = jnp.zeros(n_keys + 1, jnp.int32).at[key].add(1)
    first = lax.associative_scan(jnp.add, hist) - hist  # first sorted position of each key

    # the runs: column ix + o (o = -1, 0, 1), heights within the cutoff of each target's z
    x_t, z_t, act_t = pos[:nt, 0], pos[:nt, 1], active[:nt]
    col = ix[None, :nt] + jnp.arange(-1, 2, dtype=jnp.int32)[:, None]  # [3, nt]
    if cfg.periodic:
        col_ok = jnp.ones(col.shape, bool)
        col = jnp.mod(col, nxu)
    else:
        col_ok = (col >= 0) & (col < cfg.nx_cells)
    col = jnp.where(col_ok, col, 0)
    lo = first[col * nq + _quantum(z_t - cfg.cutoff, cfg)[None]]
    hi = jnp.where(col_ok, first[col * nq + _quantum(z_t + cfg.cutoff, cfg)[None] + 1], lo)
    max_cell = jnp.max(jnp.where(act_t[None], hi - lo, 0))

    me = jnp.arange(nt, dtype=jnp.int32)

    def candidate(carry, rank, lo_r, hi_r):
        idx, count = carry
        slot = jnp.minimum(lo_r + rank, n - 1)
        b = take(order, slot)
        dx = minimum_image(x_t - take(x_sorted, slot), length, cfg.periodic)
        dz = z_t - take(z_sorted, slot)
        ok = (lo_r + rank < hi_r) & (b != me) & (dx * dx + dz * dz < cfg.cutoff**2) & act_t
        row = jnp.where(ok & (count < k_max), count, k_max)  # row K is a dump
        # into the flat list at row * nt + me: one index vector (a [row, me] scatter builds an
        # [nt, 2] index array each time; measured 0.86 of the build's time with the flat one)
        flat = idx.at[row * nt + me].set(b, unique_indices=True, mode="promise_in_bounds")
        return flat, count + ok

    def run(carry, bounds):
        lo_r, hi_r = bounds
        ranks = jnp.arange(w_cap, dtype=jnp.int32)
        return lax.scan(lambda c, r: (candidate(c, r, lo_r, hi_r), None), carry, ranks)[0], None

    idx0 = jnp.full((k_max + 1) * nt, n, dtype=jnp.int32)
    (idx, counts), _ = lax.scan(run, (idx0, jnp.zeros(nt, jnp.int32)), (lo, hi))
    idx = idx.reshape(k_max + 1, nt)

    flags = jnp.where(max_cell > w_cap, status.CELL_OVERFLOW, 0) | jnp.where(
        jnp.max(counts) > k_max, status.NEIGHBOR_OVERFLOW, 0
    )
    return NeighborList(
        idx=idx[:k_max],
        ref_pos=pos,
        flags=flags.astype(jnp.int32),
        max_count=jnp.max(counts).astype(jnp.int32),
        max_cell=max_cell.astype(jnp.int32),
    )


def skin_flag(pos, nbrs: NeighborList, active, length, cfg: Config, member=None,
              members: int = 1):
    """status.SKIN_EXCEEDED if the list may have missed a pair within 2h.

    For any common shift c, |r_ab(now)| >= |r_ab(built)| - |d_a - c| - |d_b - c| (d the
    displacements since the build), so the list stays complete while max |d - c| < skin / 2.
    Taking c as the midrange of the displacements (not zero) means a uniform drift, such as the
    bulk flow of a channel, costs nothing: only the spread of the displacements counts.
    With `member` (int [N], each slot's member of a stacked system, `jaxsph.stacked`) each
    member has its own shift, since each drifts at its own bulk velocity; a flag per member.
    """
    dx = minimum_image(pos[:, 0] - nbrs.ref_pos[:, 0], length, cfg.periodic)
    dz = pos[:, 1] - nbrs.ref_pos[:, 1]

    def extreme(fn, seg, d):
        return fn(d) if member is None else seg(d, member, members)[member]

    def centred(d):
        hi = extreme(jnp.max, jax.ops.segment_max, jnp.where(active, d, -jnp.inf))
        lo = extreme(jnp.min, jax.ops.segment_min, jnp.where(active, d, jnp.inf))
        return jnp.where(active, d - 0.5 * (hi + lo), 0.0)

    cx, cz = centred(dx), centred(dz)
    if member is None:
        moved2 = jnp.max(cx * cx + cz * cz)
    else:
        moved2 = jax.ops.segment_max(cx * cx + cz * cz, member, members)
    return jnp.where(moved2 > (0.5 * cfg.skin * cfg.dp) ** 2, status.SKIN_EXCEEDED, 0).astype(
        jnp.int32
    )


def brute_force(pos, active, length, radius, periodic: bool) -> np.ndarray:
    """Reference all-pairs search on the host: bool [N, N], True where 0 < |r_ab| < radius."""
    pos = np.asarray(pos, dtype=np.float64)
    act = np.asarray(active)
    dx = pos[:, None, 0] - pos[None, :, 0]
    if periodic:
        dx = dx - float(length) * np.round(dx / float(length))
    dz = pos[:, None, 1] - pos[None, :, 1]
    near = dx * dx + dz * dz < radius * radius
    np.fill_diagonal(near, False)
    return near & act[:, None] & act[None, :]
