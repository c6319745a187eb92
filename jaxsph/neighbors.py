"""Dense cell-grid neighbour search, built inside jit, giving a fixed-width neighbour list.

The grid covers a fixed box with cells of side >= the list cutoff (2h + skin). Along a periodic x
the cell side is L / floor(L / cutoff), so the cells tile the period exactly and L may be a traced
parameter (changing the depth or length of a scene does not recompile). Each cell holds at most
`cell_capacity` particles; the list holds at most `max_neighbors` per particle. Both overflows are
returned as bit flags (jax-md's `did_buffer_overflow` idea), never truncated without a flag.

Construction: sort the particles by cell id, find each cell's slice from the cell counts, read the
3 x 3 cells around each particle into a candidate block, keep those within the cutoff, and compact
them to the fixed width with a cumulative-sum scatter.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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


def cell_coordinates(pos, length, cfg: Config):
    """Integer cell coordinates (ix, iz) of each particle, clamped into the grid."""
    nxu = cells_along_x(length, cfg)
    x = pos[:, 0]
    if cfg.periodic:
        csx = length / nxu
        x = jnp.mod(x, length)
    else:
        csx = cfg.cutoff
        x = x - cfg.x_min
    ix = jnp.clip(jnp.floor(x / csx).astype(jnp.int32), 0, nxu - 1)
    iz = jnp.floor((pos[:, 1] - cfg.z_min) / cfg.cutoff).astype(jnp.int32)
    iz = jnp.clip(iz, 0, cfg.nz_cells - 1)
    return ix, iz, nxu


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
    """
    n = pos.shape[0]
    nt = n if n_targets is None else n_targets
    cap, k_max = cfg.cell_capacity, cfg.max_neighbors
    nz = cfg.nz_cells
    n_cells = cfg.nx_cells * nz

    ix, iz, nxu = cell_coordinates(pos, length, cfg)
    cell = jnp.where(active, ix * nz + iz, n_cells).astype(jnp.int32)
    order = jnp.argsort(cell).astype(jnp.int32)
    count = jnp.zeros(n_cells + 1, jnp.int32).at[cell].add(1)
    start = jnp.cumsum(count) - count  # first sorted position of each cell
    count = count.at[n_cells].set(0)  # the sentinel cell is always empty
    max_cell = jnp.max(count)
    slot = jnp.arange(cap)
    table = jnp.where(
        slot[None, :] < count[:, None], order[jnp.clip(start[:, None] + slot, 0, n - 1)], n
    ).astype(jnp.int32)  # [n_cells + 1, cap]

    ix_t, iz_t, pos_t, act_t = ix[:nt], iz[:nt], pos[:nt], active[:nt]
    offsets = jnp.array([-1, 0, 1], dtype=jnp.int32)
    nix = ix_t[:, None] + offsets  # [N, 3]
    if cfg.periodic:
        nix_ok = jnp.ones_like(nix, dtype=bool)
        nix = jnp.mod(nix, nxu)
    else:
        nix_ok = (nix >= 0) & (nix < cfg.nx_cells)
    niz = iz_t[:, None] + offsets
    niz_ok = (niz >= 0) & (niz < nz)
    ncell = nix[:, :, None] * nz + niz[:, None, :]
    ncell = jnp.where(nix_ok[:, :, None] & niz_ok[:, None, :], ncell, n_cells)
    cand = table[ncell.reshape(nt, 9)].reshape(nt, 9 * cap)

    pc = pos[jnp.minimum(cand, n - 1)]  # [N, 9 cap, 2], one gather of both coordinates
    dx = minimum_image(pos_t[:, None, 0] - pc[..., 0], length, cfg.periodic)
    dz = pos_t[:, None, 1] - pc[..., 1]
    r2 = dx * dx + dz * dz
    ok = (cand < n) & (cand != jnp.arange(nt)[:, None]) & (r2 < cfg.cutoff**2) & act_t[:, None]

    # compaction to the fixed width: the k-th kept candidate goes to column k (column K is a dump)
    rank = jnp.cumsum(ok, axis=1, dtype=jnp.int32) - 1
    counts = rank[:, -1] + 1
    target = jnp.where(ok & (rank < k_max), rank, k_max)
    rows = jnp.broadcast_to(jnp.arange(nt)[:, None], cand.shape)
    idx = jnp.full((nt, k_max + 1), n, dtype=jnp.int32).at[rows, target].set(cand)[:, :k_max]
    idx = idx.T  # neighbour-major for the force sums

    flags = jnp.where(max_cell > cap, status.CELL_OVERFLOW, 0) | jnp.where(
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
