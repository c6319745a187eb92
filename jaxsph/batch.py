"""Batches of scenes for one vmapped run: padding to a common size, parameter sweeps.

    batch = stack([scene_a, scene_b])          # different tests, padded to one capacity and grid
    batch = sweep(scene, slope=[0.002, 0.004])  # one scene, several parameter values
    result = simulate(batch, duration=1.0)     # one compiled, vmapped run

Scenes of a batch must share every static option (d_p, turbulence model, sound speed, ...); the
capacity and the neighbour grid are taken as the largest any member needs.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsph.state import Config, Params, State, Tags

_SIZE_FIELDS = ("capacity", "nx_cells", "nz_cells", "z_min")


@dataclasses.dataclass(frozen=True)
class Batch:
    """A stack of scenes with a leading batch axis on state, tags and params."""

    state: State
    tags: Tags
    params: Params
    cfg: Config
    n_particles: tuple[int, ...]
    boundary: object = None  # open-boundary hook shared by all members (None: periodic ends)

    @property
    def size(self) -> int:
        return len(self.n_particles)

    def with_cfg(self, **changes) -> Batch:
        return dataclasses.replace(self, cfg=self.cfg.replace(**changes))

    def member(self, i: int):
        """(state, tags, params) of member i."""
        take = lambda tree: jax.tree.map(lambda a: a[i], tree)  # noqa: E731
        return take(self.state), take(self.tags), take(self.params)


def member_mapping() -> str:
    """How a batch's members are run: "vmap" (one vectorised program over all members) on
    accelerators, "map" (`lax.map`, one member after the other inside the compiled program) on
    the CPU, unless the environment variable JAXSPH_BATCH says "vmap", "map" or "stacked"
    (`jaxsph.stacked`: the members one particle system for their lists and rates; an option).

    On the CPU the vectorised batch is slower: its gathers and scatters carry a batch dimension,
    and its pair arrays hold every member at once. Measured on 12 tests x 4 R_d x 3 members at
    4 mm (benchmarks/batch_throughput.py): one step of all 144 members 171 ms vectorised, 110 ms
    one member at a time. Stacked, one step of the calibration's three 4 mm buckets is 1.08 to
    1.19 times as fast as mapped (a bucket 1.01 to 1.29), 1.14 with the calibration's observer,
    but the 4 mm calibration took the same CPU time cold (benchmarks/stacked_buckets.py,
    benchmarks/calibration_against_commit.py), so it is not the default. Mapped and vectorised
    members give their single runs' results to the bit, stacked ones to float32 round-off."""
    mode = os.environ.get("JAXSPH_BATCH", "")
    if mode not in ("", *MAPPINGS):
        raise ValueError(f"JAXSPH_BATCH={mode!r}; expected one of {', '.join(MAPPINGS)}")
    return mode or ("map" if jax.default_backend() == "cpu" else "vmap")


MAPPINGS = ("vmap", "map", "stacked")


def stackable(cfg: Config, boundary=None, mode: str | None = None) -> bool:
    """Whether a batch's chunk runs its members stacked (`jaxsph.stacked`): mode (or
    `member_mapping`) "stacked", periodic ends and scheme "consistent"; otherwise such a batch
    is mapped member by member."""
    return (mode or member_mapping()) == "stacked" and boundary is None and cfg.consistent


def over_members(fn, in_axes=0, mode: str | None = None):
    """fn mapped over the leading member axis of its arguments, as `member_mapping` says (or
    `mode`). in_axes: 0 or None per positional argument, as for jax.vmap (None: shared)."""
    mode = mode or member_mapping()
    if mode == "stacked":  # (a chunk is stacked by `stackable`; anything else is mapped)
        mode = "map"
    if mode == "vmap":
        return jax.vmap(fn, in_axes=in_axes)

    def mapped(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        if any(ax not in (0, None) for ax in axes):
            raise ValueError(f"in_axes must be 0 or None, got {in_axes}")

        def one(xs):
            it = iter(xs)
            return fn(*[next(it) if ax == 0 else a for a, ax in zip(args, axes, strict=True)])

        return lax.map(one, tuple(a for a, ax in zip(args, axes, strict=True) if ax == 0))

    return mapped


def common_config(cfgs) -> Config:
    """The configuration that fits every member: equal static options, largest size."""
    first = cfgs[0]
    for c in cfgs[1:]:
        diff = [f.name for f in dataclasses.fields(Config) if f.name not in _SIZE_FIELDS
                and f.name not in ("cell_capacity", "max_neighbors", "ghost_capacity",
                                   "bed_slots")
                and getattr(c, f.name) != getattr(first, f.name)]
        if diff:
            raise ValueError(f"scenes in one batch must share their static options; they differ in"
                             f" {diff}. Run them as separate batches.")
    z_min = min(c.z_min for c in cfgs)
    z_max = max(c.z_max for c in cfgs)
    nz = int(np.ceil((z_max - z_min) / first.cutoff - 1e-9))
    return first.replace(
        capacity=max(c.capacity for c in cfgs),
        nx_cells=max(c.nx_cells for c in cfgs),
        nz_cells=nz,
        z_min=z_min,
        cell_capacity=max(c.cell_capacity for c in cfgs),
        max_neighbors=max(c.max_neighbors for c in cfgs),
        ghost_capacity=max(c.ghost_capacity for c in cfgs),
        bed_slots=max(c.bed_slots for c in cfgs),
    )


def pad(state: State, tags: Tags, capacity: int, z_park: float):
    """Pads a scene's arrays with inactive slots up to `capacity` (parked at z = z_park)."""
    n = state.rho.shape[0]
    extra = capacity - n
    if extra < 0:
        raise ValueError(f"cannot pad {n} slots down to a capacity of {capacity}")
    if extra == 0:
        return state, tags
    park = jnp.zeros((extra, 2), state.pos.dtype).at[:, 1].set(z_park)
    st = State(
        pos=jnp.concatenate([state.pos, park]),
        vel=jnp.concatenate([state.vel, jnp.zeros((extra, 2), state.vel.dtype)]),
        rho=jnp.concatenate([state.rho, jnp.full((extra,), state.rho[0], state.rho.dtype)]),
    )
    tg = Tags(
        kind=jnp.concatenate([tags.kind, jnp.zeros((extra,), tags.kind.dtype)]),
        active=jnp.concatenate([tags.active, jnp.zeros((extra,), bool)]),
    )
    return st, tg


def stack(scenes) -> Batch:
    """Stacks scenes (each a `Scene`) into one `Batch`, padded to a common capacity and grid."""
    scenes = list(scenes)
    if not scenes:
        raise ValueError("stack() needs at least one scene")
    hooks = {getattr(s, "boundary", None) for s in scenes}
    if len(hooks) > 1:
        raise ValueError("scenes in one batch must share their boundary treatment (all periodic, "
                         "or all the same inflow/outflow hook)")
    cfg = common_config([s.cfg for s in scenes])
    padded = [pad(s.state, s.tags, cfg.capacity, cfg.z_min) for s in scenes]
    st = jax.tree.map(lambda *a: jnp.stack(a), *[p[0] for p in padded])
    tg = jax.tree.map(lambda *a: jnp.stack(a), *[p[1] for p in padded])
    pr = jax.tree.map(lambda *a: jnp.stack(a), *[s.params for s in scenes])
    return Batch(state=st, tags=tg, params=pr, cfg=cfg,
                 n_particles=tuple(s.n_particles for s in scenes), boundary=hooks.pop())


def sweep(scene, **values) -> Batch:
    """A batch of copies of one scene, one member per value of the named Params fields.

    Example: sweep(scene, rd=np.linspace(0.004, 0.024, 8)). Several fields must have equal lengths.

    The particles are those of `scene`, so a channel whose depth is stated above the sphere
    crests (its model is H + R_d deep, `jaxsph.datum`) cannot sweep R_d or the depth: build one
    channel per value and `stack` them.
    """
    datum = getattr(scene, "datum", None)
    fixed = {"depth", "rd"} if datum is not None and datum.crest else set()
    if fixed & set(values):
        raise ValueError(
            f"sweep() keeps the scene's particles, but {', '.join(sorted(fixed & set(values)))}"
            " sets the model's depth here (with the crest datum the model is H + R_d deep);"
            " build one scene per value and stack them: stack([jaxsph.channel(..., rd=r) for r"
            " in values])")
    lengths = {k: len(np.atleast_1d(v)) for k, v in values.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"swept fields need equal lengths, got {lengths}")
    m = next(iter(lengths.values()))
    bcast = lambda a: jnp.broadcast_to(a, (m,) + jnp.shape(a))  # noqa: E731
    params = jax.tree.map(bcast, scene.params)
    dtype = scene.params.rd.dtype
    params = params._replace(**{k: jnp.asarray(np.atleast_1d(v), dtype) for k, v in values.items()})
    return Batch(state=jax.tree.map(bcast, scene.state), tags=jax.tree.map(bcast, scene.tags),
                 params=params, cfg=scene.cfg, n_particles=(scene.n_particles,) * m,
                 boundary=getattr(scene, "boundary", None))
