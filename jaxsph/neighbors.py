"""Dense cell-grid neighbour search, built inside jit, giving a fixed-width neighbour list.

The grid covers a fixed box with cells of side >= the list cutoff (2h + skin). Along a periodic x
the cell side is L / floor(L / cutoff), so the cells tile the period exactly and L may be a traced
parameter (changing the depth or length of a scene does not recompile). A particle's candidates
are the particles of the three grid columns around it within the cutoff in z; each column's
run holds at most `cell_capacity` particles, and the list holds at most `max_neighbors` per
particle. Both overflows are returned as bit flags (jax-md's `did_buffer_overflow` idea), never
truncated without a flag.

Construction (no quadratic work, no host round trip): sort the particles once by (column,
height in eighths of a cell), find each candidate run by two binary searches in the sorted keys,
keep the candidates within the cutoff, and compact them to the fixed width by their running
count. All candidate arrays are candidate-major [M, N], so that every operation vectorises over
the particles."""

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


SEARCH = "scan_unrolled"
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


def running_count(mask):
    """Inclusive running count of a bool [M, N] along its leading axis, as int32 [M, N].

    A scan (M vectorised additions of N-vectors): jnp.cumsum lowers to a reduce-window that is
    quadratic in M on the CPU (measured: 3.5 ms against 0.3 ms for M = 60, N = 10^4)."""
    step = lambda c, row: (c + row, c + row)  # noqa: E731
    zero = jnp.zeros(mask.shape[1:], jnp.int32)
    return lax.scan(step, zero, mask.astype(jnp.int32))[1]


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

    The particles are sorted by (grid column, height) once. A particle's candidates are then
    three contiguous runs of the sorted order, one per neighbouring column, each holding the
    particles of that column within the cutoff in z (two binary searches per run): 3
    `cfg.cell_capacity` candidates, about 2 / 3 of the 3 x 3 cells' block. Those within the
    cutoff are compacted to the fixed width K by their running count.
    """
    n = pos.shape[0]
    nt = n if n_targets is None else n_targets
    w_cap, k_max = cfg.cell_capacity, cfg.max_neighbors
    nq = cfg.nz_cells * Z_QUANTA

    ix, zq, nxu = _column_and_quantum(pos, length, cfg)
    key = jnp.where(active, ix * nq + zq, cfg.nx_cells * nq).astype(jnp.int32)
    order = jnp.argsort(key).astype(jnp.int32)
    key_sorted, pos_sorted = key[order], pos[order]

    # the runs: column ix + o (o = -1, 0, 1), heights within the cutoff of each target's z
    z_t = pos[:nt, 1]
    offsets = jnp.arange(-1, 2, dtype=jnp.int32)[:, None]
    col = ix[None, :nt] + offsets  # [3, nt]
    if cfg.periodic:
        col_ok = jnp.ones(col.shape, bool)
        col = jnp.mod(col, nxu)
    else:
        col_ok = (col >= 0) & (col < cfg.nx_cells)
    lo = jnp.searchsorted(key_sorted, col * nq + _quantum(z_t - cfg.cutoff, cfg)[None],
                          side="left", method="scan").astype(jnp.int32)
    hi = jnp.searchsorted(key_sorted, col * nq + _quantum(z_t + cfg.cutoff, cfg)[None],
                          side="right", method="scan").astype(jnp.int32)
    hi = jnp.where(col_ok, hi, lo)
    run = hi - lo
    max_cell = jnp.max(jnp.where(active[None, :nt], run, 0))

    slot = lo[:, None, :] + jnp.arange(w_cap, dtype=jnp.int32)[None, :, None]  # [3, W, nt]
    in_run = (slot < hi[:, None, :]).reshape(3 * w_cap, nt)
    slot = jnp.minimum(slot, n - 1).reshape(3 * w_cap, nt)
    cand = order[slot]  # [M, nt], candidate-major: every operation below vectorises over nt
    pc = pos_sorted[slot]
    dx = minimum_image(pos[None, :nt, 0] - pc[..., 0], length, cfg.periodic)
    dz = z_t[None, :] - pc[..., 1]
    ok = (in_run & (cand != jnp.arange(nt, dtype=jnp.int32)[None, :])
          & (dx * dx + dz * dz < cfg.cutoff**2) & active[None, :nt])

    # compaction to the fixed width: the k-th kept candidate goes to row k (row K is a dump)
    count = running_count(ok)
    counts = count[-1]
    target = jnp.where(ok & (count <= k_max), count - 1, k_max)
    cols = jnp.broadcast_to(jnp.arange(nt, dtype=jnp.int32)[None, :], cand.shape)
    idx = jnp.full((k_max + 1, nt), n, dtype=jnp.int32).at[target, cols].set(cand)[:k_max]

    flags = jnp.where(max_cell > w_cap, status.CELL_OVERFLOW, 0) | jnp.where(
        jnp.max(counts) > k_max, status.NEIGHBOR_OVERFLOW, 0
    )
    return NeighborList(
        idx=idx,
        ref_pos=pos,
        flags=flags.astype(jnp.int32),
        max_count=jnp.max(counts).astype(jnp.int32),
        max_cell=max_cell.astype(jnp.int32),
    )


def skin_flag(pos, nbrs: NeighborList, active, length, cfg: Config):
    """status.SKIN_EXCEEDED if the list may have missed a pair within 2h.

    For any common shift c, |r_ab(now)| >= |r_ab(built)| - |d_a - c| - |d_b - c| (d the
    displacements since the build), so the list stays complete while max |d - c| < skin / 2.
    Taking c as the midrange of the displacements (not zero) means a uniform drift, such as the
    bulk flow of a channel, costs nothing: only the spread of the displacements counts.
    """
    dx = minimum_image(pos[:, 0] - nbrs.ref_pos[:, 0], length, cfg.periodic)
    dz = pos[:, 1] - nbrs.ref_pos[:, 1]

    def centred(d):
        hi = jnp.max(jnp.where(active, d, -jnp.inf))
        lo = jnp.min(jnp.where(active, d, jnp.inf))
        return jnp.where(active, d - 0.5 * (hi + lo), 0.0)

    cx, cz = centred(dx), centred(dz)
    moved2 = jnp.max(cx * cx + cz * cz)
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
