"""A batch's members stacked into one particle system for the pair work of each step.

On the CPU a batch of small scenes (a calibration bucket: 6 to 15 channels of a few hundred
particles) runs its members one after the other (`batch.member_mapping`), because a vmapped
neighbour list and vmapped pair sums carry a batch dimension through every gather. Stacked, the
members' particles are one system of M N slots for the two things that gather pairs, the
neighbour list and the rate evaluation, and everything else of a step (the time step, the
integrator's updates, the status flags, the observers, the cell order) is vmapped over the
members as before:

- the list: each member raised in z by its grid's height and two cells (`lift`), one grid M
  times as tall, so that no pair joins two members; the surface ghosts' sources are chosen
  among all members at once, each mirrored about its own member's surface;
- the rates: the parameters one value per particle (`physics.rates._rates`), each member's bed
  in the first bed_slots slots of its block of N;
- the skin check: each member with its own common shift (each drifts at its own bulk
  velocity), a flag per member.

The carry keeps its batched layout [M, N, ...], so checkpoints, tangents and observers see the
same arrays as a mapped batch; the list lives only inside a chunk, packed into arrays with a
leading M (`pack`) so that it passes through the chunk's loops like a mapped batch's lists.
Results equal a mapped batch's to float32 round-off (the pair sums in another order). Periodic
ends only; scheme "consistent" (its density diffusion needs no Shepard filter). Selected by
`batch.member_mapping` ("stacked").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import ghosts
from jaxsph.neighbors import NeighborList
from jaxsph.physics.rates import compute_rates, drift_rates
from jaxsph.state import Config


def joined_config(cfg: Config, members: int) -> Config:
    """The configuration of the stacked system's list: a grid M times as tall (with two cells
    between members) and M members' ghost slots."""
    return cfg.replace(nz_cells=members * (cfg.nz_cells + 2),
                       ghost_capacity=members * cfg.ghost_capacity)


def lift(members: int, n: int, cfg: Config, dtype):
    """Each slot's rise in z [M N] in the stacked list: member k by k (nz_cells + 2) cutoffs."""
    rise = jnp.arange(members, dtype=dtype) * ((cfg.nz_cells + 2) * cfg.cutoff)
    return jnp.repeat(rise, n)


def flat(tree):
    """[M, N, ...] -> [M N, ...], every array of a pytree."""
    return jax.tree.map(lambda a: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]), tree)


def unflat(tree, members: int):
    return jax.tree.map(lambda a: a.reshape((members, a.shape[0] // members) + a.shape[1:]), tree)


def per_particle(params, n: int):
    """The members' parameters [M] as one value per slot [M N] (body_force [M N, 2]), but the
    period L, which the members share (`check_shared_length`): a traced L per particle made
    each pair's minimum image a division by an array, and a stacked rate evaluation 1.25 to 1.3
    times as dear (measured on the calibration's 6-member bucket at 4 mm)."""
    full = jax.tree.map(lambda a: jnp.repeat(a, n, axis=0), params)
    return full._replace(length=params.length[0])


def check_shared_length(params) -> None:
    """Raises ValueError unless every member has the same period L (host values)."""
    length = np.asarray(params.length)
    if length.size and not np.all(length == length.flat[0]):
        raise ValueError(f"stacked members must share their period L; got {np.unique(length)} m."
                         " Map them (JAXSPH_BATCH=map) or give them one length")


def pack(nb: NeighborList, members: int) -> NeighborList:
    """The stacked system's list as arrays with a leading M (reshaped, not copied): so that it
    passes through a chunk's carry like a mapped batch's lists. Only `unpack` reads it."""
    def split(a):  # [M G] -> [M, G]
        return a.reshape(members, -1)

    return NeighborList(
        idx=nb.idx.reshape(members, nb.idx.shape[0], nb.idx.shape[1] // members),
        ref_pos=nb.ref_pos.reshape(members, nb.ref_pos.shape[0] // members, 2),
        flags=jnp.broadcast_to(nb.flags, (members,)),
        max_count=jnp.broadcast_to(nb.max_count, (members,)),
        max_cell=jnp.broadcast_to(nb.max_cell, (members,)),
        ghost_src=None if nb.ghost_src is None else split(nb.ghost_src),
        ghost_active=None if nb.ghost_active is None else split(nb.ghost_active))


def unpack(nbrs: NeighborList) -> NeighborList:
    m, k, n = nbrs.idx.shape
    return NeighborList(
        idx=nbrs.idx.reshape(k, m * n), ref_pos=nbrs.ref_pos.reshape(-1, 2),
        flags=nbrs.flags[0], max_count=nbrs.max_count[0], max_cell=nbrs.max_cell[0],
        ghost_src=None if nbrs.ghost_src is None else nbrs.ghost_src.reshape(-1),
        ghost_active=None if nbrs.ghost_active is None else nbrs.ghost_active.reshape(-1))


class Stacked(NamedTuple):
    """The stacked forms of the operations a chunk gathers pairs in (`integrate.make_chunk`),
    each on a batch's arrays [M, N, ...] and Params [M]."""

    cfg: Config

    def build(self, pos, tags, params):
        m, n = tags.active.shape
        cj = joined_config(self.cfg, m)
        nb = ghosts.build(pos.reshape(m * n, 2), flat(tags), per_particle(params, n), cj,
                          lift=lift(m, n, self.cfg, pos.dtype))
        return pack(nb, m)

    def skin_flag(self, pos, keep, nbrs, params):
        m, n = keep.shape
        member = jnp.repeat(jnp.arange(m, dtype=jnp.int32), n)
        return ghosts.skin_flag(pos.reshape(m * n, 2), keep.reshape(m * n), unpack(nbrs),
                                per_particle(params, n), joined_config(self.cfg, m),
                                lift=lift(m, n, self.cfg, pos.dtype), member=member, members=m)

    # The bed's extrapolation is evaluated on every slot (bed_slots is not used): the members'
    # beds are not one block of slots, and gathering them cost more than it saved (measured on
    # the 6-member bucket at 4 mm: a rate evaluation 1.12 ms with the beds gathered, 1.00 over
    # every slot)

    def rates(self, state, tags, nbrs, params, bed_slots: int = 0):
        m, n = tags.active.shape
        r = compute_rates(flat(state), flat(tags), unpack(nbrs), per_particle(params, n),
                          joined_config(self.cfg, m))
        return unflat(r, m)

    def drift_rates(self, state, tags, nbrs, params, dt, bed_slots: int = 0):
        m, n = tags.active.shape
        rho, r = drift_rates(flat(state), flat(tags), unpack(nbrs), per_particle(params, n),
                             joined_config(self.cfg, m), jnp.repeat(dt, n))
        return rho.reshape(m, n), unflat(r, m)
