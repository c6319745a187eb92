"""Mirror ghost particles above the flat free surface of a uniform channel.

A fluid particle near the free surface has no neighbours above it, so its kernel sums are
incomplete: the corrected gradients of the consistent scheme become ill-conditioned there and
blow up (measured in issue 13's prototypes within 8 to 34 steps). In a periodic uniform flow the
surface is flat, at z_s = D + dz / 2 (the lattice's top row sits at D and carries dz of water;
over the no-slip wall z_s = D, `surface_elevation`), so its neighbours can be supplied by mirror
images: a ghost of each fluid particle within the
neighbour cutoff below z_s sits at (x, 2 z_s - z) with

- density 2 rho_0 - rho (pressure odd, P = 0 on the surface),
- velocity (u, w), both even (with w reversed the continuity sum is no longer the negative adjoint
  of the pressure gradient across the surface, and a channel blew up within 46 steps),
- SPS shear stress odd, normal SPS stresses even (the surface carries no shear).

The ghosts live in `Config.ghost_capacity` fixed slots appended after the particles, only inside
a neighbour list and a rate evaluation: the state never holds them. They are neighbours but have
no neighbour list of their own (the list is [K, N]: its indices run over the N + G slots), so a
rate evaluation costs only the extra pairs across the surface. Their sources are chosen at
each neighbour rebuild as the fluid particles within the cutoff below the surface, and their
positions, velocities and densities follow the sources at every evaluation. If a fluid particle
within the cutoff below the surface found no slot, the list sets status.GHOST_OVERFLOW and the
host grows the slots.

With inflow/outflow ends (`boundaries.open_channel`, issue 15) the buffer particles near the
surface are mirrored too, so that the fluid next to either end has a complete support. The mirror
stays the flat plane z_s: it holds the surface at the uniform flow's level everywhere, the open
channel's depth included, which suits the uniform flows this project calibrates on (measured in
benchmarks/open_channel.py: the top particles stay within 0.3 mm of H); a gradually varied flow,
whose surface is not level, would need the mirror about a local surface instead.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph import neighbors, status
from jaxsph.neighbors import NeighborList
from jaxsph.state import FLUID, GHOST, Config, Params, State, Tags, buffer_mask, row_count

# sign of each SPS component (tau_xx, tau_xz, tau_zz) on a ghost
TAU_PARITY = (1.0, -1.0, 1.0)


def surface_elevation(depth, dp: float, noslip: bool = False):
    """The mirror plane z_s of the surface ghosts for a model depth D (`scenes.channel`).

    Over the dummy wall (Config.wall = "dummy") the rows sit at z = k dz, dz = D / round(D / d_p),
    and z_s = D + dz / 2: the top row at z = D carries dz of water, so the fluid's weight per unit
    area, rho_0 D, is the hydrostatic pressure on the bed row z = 0 with P = 0 at z_s. Over the
    no-slip wall the rows sit at (k - 1/2) dz, the water fills (0, D] and z_s = D."""
    if noslip:
        return depth
    rows = row_count(depth, dp)
    return depth * (1.0 + 0.5 / rows)


def ghost_slots(nx: int, cfg: Config) -> int:
    """Slots for a channel of up to nx columns: the rows within the cutoff below the surface
    (rows at least 0.95 d_p apart, as round(H / d_p) >= 10 rows make them), one spare row, and a
    quarter more for rows that are not level. It depends on nx and d_p only, so that the scenes
    of one batch, sized by their largest length, share it."""
    rows = int(cfg.cutoff / (0.95 * cfg.dp)) + 2
    return int(1.25 * nx * rows) + 8


def select(pos, tags: Tags, params: Params, cfg: Config):
    """The ghost sources: indices [G] of the fluid (and buffer) particles within the list
    cutoff below the surface (in slot order, padded with other slots), which of them are in use
    (bool [G]), and the overflow flag if more than G particles are within the band."""
    g = cfg.ghost_capacity
    n = pos.shape[0]
    if g >= n:
        raise ValueError(f"ghost_capacity = {g} must be smaller than the {n} particle slots")
    z_s = surface_elevation(params.depth, cfg.dp, cfg.noslip)
    # with inflow/outflow ends the buffer particles are mirrored too, so that the fluid next to
    # the ends has a complete support above the surface there as well
    water = ((tags.kind == FLUID) & tags.active) | buffer_mask(tags)
    band = water & (pos[:, 1] > z_s - cfg.cutoff)
    # the band's slots first: a stable partition by one packed sort (lax.top_k of the heights
    # cost 1.1 ms at 10^4 particles and 5 ms at 4 x 10^4, this 0.4 and 2)
    src = neighbors.stable_argsort(jnp.where(band, 0, 1), 2)[:g]
    flag = jnp.where(jnp.sum(band) > g, status.GHOST_OVERFLOW, 0).astype(jnp.int32)
    return src, band[src], flag


def mirror_positions(pos_src, params: Params, cfg: Config, src=None):
    """The ghosts' positions of sources at pos_src; with one depth per particle (a stacked
    system, `jaxsph.stacked`) each source's own, `src` their slots."""
    depth = params.depth if jnp.ndim(params.depth) == 0 else params.depth[src]
    z_s = surface_elevation(depth, cfg.dp, cfg.noslip)
    return jnp.stack([pos_src[:, 0], 2.0 * z_s - pos_src[:, 1]], -1)


def extend(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config):
    """The state and tags with the ghosts of `nbrs` appended (N + G slots)."""
    src = nbrs.ghost_src
    gpos = mirror_positions(state.pos[src], params, cfg, src)
    gvel = state.vel[src]
    grho = 2.0 * cfg.rho0 - state.rho[src]
    ext = State(jnp.concatenate([state.pos, gpos]), jnp.concatenate([state.vel, gvel]),
                jnp.concatenate([state.rho, grho]))
    kind = jnp.concatenate([tags.kind, jnp.full(src.shape, GHOST, tags.kind.dtype)])
    return ext, Tags(kind, jnp.concatenate([tags.active, nbrs.ghost_active]))


def mirror_density(rho, src, cfg: Config):
    """The densities of the particles [N] and their ghosts [G] (after a density update)."""
    return jnp.concatenate([rho, 2.0 * cfg.rho0 - rho[src]])


def _listed(pos, src, params: Params, cfg: Config, lift):
    """The positions a list is built from: the particles' and, with ghost slots (src not None),
    their ghosts'; with `lift` [N] (a stacked system, `jaxsph.stacked`) each raised by its
    member's lift, so that no pair joins two members; and the period."""
    pos_e = pos if src is None else jnp.concatenate(
        [pos, mirror_positions(pos[src], params, cfg, src)])
    if lift is not None:
        up = lift if src is None else jnp.concatenate([lift, lift[src]])
        pos_e = pos_e.at[:, 1].add(up)
    return pos_e, params.length


def build(pos, tags: Tags, params: Params, cfg: Config, lift=None) -> NeighborList:
    """The neighbour list of the particles and, with ghost slots, of their surface ghosts
    (lift: `_listed`)."""
    if not cfg.ghost_capacity:
        pos_e, length = _listed(pos, None, params, cfg, lift)
        return neighbors.build(pos_e, tags.active, length, cfg)
    src, gact, flag = select(pos, tags, params, cfg)
    pos_e, length = _listed(pos, src, params, cfg, lift)
    nb = neighbors.build(pos_e, jnp.concatenate([tags.active, gact]), length, cfg,
                         n_targets=pos.shape[0])
    return nb._replace(flags=nb.flags | flag, ghost_src=src, ghost_active=gact)


def skin_flag(pos, keep, nbrs: NeighborList, params: Params, cfg: Config, lift=None,
              member=None, members: int = 1):
    """neighbors.skin_flag over the particles and their ghosts (a ghost moves as its source does,
    mirrored, which a common shift of the particles alone does not cover). The list's ref_pos
    holds all N + G slots. lift: `_listed`; member, members: a flag per member
    (`neighbors.skin_flag`), a ghost in its source's member."""
    if not cfg.ghost_capacity:
        pos_e, length = _listed(pos, None, params, cfg, lift)
        return neighbors.skin_flag(pos_e, nbrs, keep, length, cfg, member, members)
    src = nbrs.ghost_src
    pos_e, length = _listed(pos, src, params, cfg, lift)
    keep_e = jnp.concatenate([keep, nbrs.ghost_active & keep[src]])
    member_e = None if member is None else jnp.concatenate([member, member[src]])
    return neighbors.skin_flag(pos_e, nbrs, keep_e, length, cfg, member_e, members)
