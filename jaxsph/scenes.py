"""Scene builders: lattice placement, dummy-particle walls, hydrostatic density, padding.

A `Scene` bundles the initial `State`, the `Tags`, the traced `Params` and the static `Config`.

**Choice (lattice):** the fluid sits on a lattice of n_z = round(D / d_p) rows at z = k dz,
k = 1..n_z, with dz = D / n_z, and n_x = round(L / d_p) columns at x = (i + 1/2) dx, dx = L / n_x;
the three bed rows sit at z = 0, -dz, -2dz. D is the model's depth above the zero-velocity plane:
H + R_d for a depth H stated above the sphere crests (the default datum), H for one stated above
the zero-velocity plane (`jaxsph.datum`). Each particle has mass rho_0 dx dz. The water above the
bed therefore weighs exactly rho_0 D per unit area, so the bed shear stress is rho g D S0 (Eq. 22)
whatever d_p, and the period is tiled exactly. When D / d_p and L / d_p are integers this is the
spec's square lattice with m = rho_0 d_p^2; otherwise the rows are up to a few per cent apart from
d_p, and the kernel still uses h = 1.2 d_p.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from jaxsph import ghosts
from jaxsph.datum import BED_DATUM, Datum
from jaxsph.physics.pressure import hydrostatic_density
from jaxsph.state import (
    BED,
    FLUID,
    GRAVITY,
    NU0,
    RHO0,
    Config,
    Params,
    State,
    Tags,
    make_params,
    row_count,
)

MIN_ROWS = 10  # fewest particles over the depth that the solver accepts
MIN_COLUMNS = 9  # fewest particle columns of a periodic channel: 3 cutoffs (2h + skin) of cells
BED_ROWS = 3


@dataclasses.dataclass(frozen=True)
class Scene:
    """Initial condition and configuration of one scene (host object, not a pytree)."""

    state: State
    tags: Tags
    params: Params
    cfg: Config
    n_particles: int  # active particles (capacity may be larger)
    datum: Datum | None = None  # how the stated depth is referred (channels; None otherwise)
    depth: float | None = None  # the stated depth H above the datum [m] (params.depth is the
    # model's depth D above the zero-velocity plane, `Datum.model_depth`)

    def with_cfg(self, **changes) -> Scene:
        return dataclasses.replace(self, cfg=self.cfg.replace(**changes))


def _lattice(nx, dx, rows_z):
    x = (np.arange(nx) + 0.5) * dx
    xx, zz = np.meshgrid(x, np.asarray(rows_z), indexing="xy")
    return np.stack([xx.ravel(), zz.ravel()], -1)


def _grid_box(length, z_lo, z_hi, cfg_kw, dp):
    probe = Config(dp=dp, capacity=1, nx_cells=3, nz_cells=1, z_min=0.0, **cfg_kw)
    cut = probe.cutoff
    z_min = z_lo - cut
    nz = int(np.ceil((z_hi + cut - z_min) / cut))
    nx = int(np.floor(length / cut))
    return nx, nz, z_min


def check_columns(columns, name: str = "--columns") -> None:
    """Raises ValueError if a periodic channel of `columns` particle columns (None: not given)
    is too short for the neighbour grid; `name` is how the message calls the option."""
    if columns is not None and columns < MIN_COLUMNS:
        raise ValueError(f"{name} {columns}: the neighbour grid needs a periodic length of at"
                         f" least 3 cutoffs (2h + skin), {MIN_COLUMNS} columns of d_p")


def periodic_length(depth, dp, *, columns=None, length_over_h=4.0):
    """The periodic length L [m]: columns x d_p where `columns` is given, else length_over_h x H."""
    return columns * dp if columns is not None else length_over_h * depth


def check_channel(*, depth, slope, rd, dp, sphere_diameter, length, datum: Datum = BED_DATUM):
    """Eager checks of a channel's inputs, before anything is compiled; raises ValueError.

    depth is the stated H above `datum`; the rows counted are those of the model's depth
    D = datum.model_depth(H, R_d).
    """
    if not np.isfinite(depth) or depth <= 0:
        raise ValueError(f"depth H = {depth} m must be positive (e.g. --depth 0.05)")
    if not np.isfinite(slope) or slope < 0 or slope >= 1:
        raise ValueError(f"slope S0 = {slope} must lie in [0, 1) (e.g. --slope 0.004)")
    if not np.isfinite(dp) or dp <= 0:
        raise ValueError(f"d_p = {dp} m must be positive (e.g. --dp 0.002)")
    if sphere_diameter <= 0:
        raise ValueError(f"sphere diameter d_s = {sphere_diameter} m must be positive")
    if not (0.0 < rd <= sphere_diameter):
        raise ValueError(
            f"R_d = {rd} m lies outside (0, d_s] = (0, {sphere_diameter}]; the roughness zone"
            " cannot be thicker than one sphere"
        )
    datum.check(sphere_diameter)
    if not datum.crest and rd >= depth:
        raise ValueError(f"R_d = {rd} m must be smaller than the depth H = {depth} m (datum bed:"
                         " H is measured from the zero-velocity plane, so the zone must lie"
                         " below the surface)")
    if datum.crest and datum.offset >= depth:
        raise ValueError(f"datum offset {datum.offset} m must be smaller than the depth H ="
                         f" {depth} m above that datum")
    model_depth = float(datum.model_depth(depth, rd))
    rows = row_count(model_depth, dp)
    if rows < MIN_ROWS:
        what = (f"H = {depth} m" if not datum.crest else
                f"the model's depth H + R_d = {model_depth:.4g} m")
        raise ValueError(
            f"d_p = {dp} m gives {rows} particles over {what}; at least {MIN_ROWS} are"
            f" needed, so use d_p <= {model_depth / MIN_ROWS:.4g} m"
        )
    if length is not None and length <= 0:
        raise ValueError(f"domain length L = {length} m must be positive")


def channel(
    *,
    depth: float,
    slope: float,
    rd: float,
    dp: float,
    length: float | None = None,
    sphere_diameter: float = 0.024,
    cd: float = 1.0,
    nu: float = NU0,
    wake: float = 0.0,
    velocity: Callable[[np.ndarray], np.ndarray] | None = None,
    capacity: int | None = None,
    length_max: float | None = None,
    depth_max: float | None = None,
    dtype=None,
    jitter: float = 0.0,
    seed: int = 0,
    scheme: str = "consistent",
    datum: Datum | str | None = None,
    normal_gravity: float = 1.0,
    **cfg_kw,
) -> Scene:
    """A periodic, uniform open channel over a dummy-particle bed (spec sections 1 and 5).

    The fluid fills the model's depth D = datum.model_depth(H, R_d) above the zero-velocity
    plane z = 0: H + R_d (less the datum's offset) in the default crest reading, H in the bed
    reading (`jaxsph.datum`). `params.depth` is D; the scene keeps H and the datum.

    The default scheme="consistent" (spec section 10, `Config.scheme`) gives the channel
    surface-ghost slots (`ghosts.py`) and an initial density hydrostatic below the mirror plane
    z_s = H + dz / 2; scheme="k17" is the reference study's scheme, with P = 0 at z = H.

    Args:
      depth, slope, rd, dp: H [m] (above the datum), S0 [-], R_d [m], d_p [m].
      length: domain length L [m], default 4 D.
      sphere_diameter, cd, nu, wake: d_s [m], C_d, nu_0 [m^2/s], Coles' Pi.
      velocity: initial streamwise velocity u(z) [m/s] as a function of z (None: at rest).
      capacity: padded particle count N_max (default: the particle count).
      dtype: float dtype of the arrays (default: JAX's default float).
      jitter: a disordered start: each fluid particle moved by up to jitter * d_p along each
        axis (uniform, seeded by `seed`), before the density and velocity are set.
      scheme: "consistent" (default) or "k17" (`Config.scheme`).
      datum: where H is referred (`jaxsph.datum.Datum`, "crest" or "bed"; None: the default,
        crest).
      length_max, depth_max: size the neighbour grid for the largest scene of a batch
        (depth_max: its model depth D).
      normal_gravity: the bed-normal gravity g cos(theta) scaled by this factor in (0, 1] (the
        rest cancelled by a bed-normal body force, `Params.body_force`; the start's hydrostatic
        density follows), the streamwise g sin(theta) unchanged. In a uniform flow the
        bed-normal gravity only sets the hydrostatic pressure, and the weakly compressible
        fluid's error is its compression rho_0 g_n D / c_0^2 (measured:
        benchmarks/diagnostics/sound_speed_bias.py): a factor (c_0 / c)^2 runs at c_0 with the
        compression of a sound speed c (`calibration.ensemble`, Sound speed).
      **cfg_kw: further `Config` fields (turbulence, sound_speed, cfl, dt, ...).
    """
    datum = Datum.of(datum)
    if not 0.0 < normal_gravity <= 1.0:
        raise ValueError(f"normal_gravity = {normal_gravity} must lie in (0, 1]: it scales the"
                         " bed-normal gravity down, never up or to zero")
    check_channel(depth=depth, slope=slope, rd=rd, dp=dp, sphere_diameter=sphere_diameter,
                  length=length, datum=datum)
    stated = float(depth)
    depth = float(datum.model_depth(stated, rd))
    length = 4.0 * depth if length is None else length
    if not 0.0 <= jitter < 0.5:
        raise ValueError(f"jitter = {jitter} d_p must lie in [0, 0.5): a larger one can put a"
                         " fluid particle on the bed or on top of another")
    nx, nzf = int(round(length / dp)), row_count(depth, dp)
    dx, dz = length / nx, depth / nzf
    probe = Config(dp=dp, capacity=1, nx_cells=3, nz_cells=1, z_min=0.0,
                   **{**cfg_kw, "scheme": scheme})
    half = 0.5 if probe.noslip else 0.0  # the no-slip wall's rows sit half a row lower
    fluid = _lattice(nx, dx, dz * (np.arange(1, nzf + 1) - half))
    if jitter:
        rng = np.random.default_rng(seed)
        fluid = fluid + jitter * dp * rng.uniform(-1.0, 1.0, fluid.shape)
        fluid[:, 0] = np.mod(fluid[:, 0], length)
    bed = _lattice(nx, dx, -dz * (np.arange(BED_ROWS) + half))
    u = np.zeros(len(fluid)) if velocity is None else np.asarray(velocity(fluid[:, 1]), float)
    vel_f = np.stack([u, np.zeros_like(u)], -1)
    surface = depth
    cfg_kw = {**cfg_kw, "scheme": scheme}
    if scheme == "consistent" and cfg_kw.get("periodic", True):
        nx_max = max(nx, int(round((length_max or length) / dp)))
        if "ghost_capacity" not in cfg_kw:
            cfg_kw = {**cfg_kw, "ghost_capacity": ghosts.ghost_slots(nx_max, probe)}
        # Config.bed_slots, sized like the ghost slots by the longest scene of a batch
        cfg_kw.setdefault("bed_slots", BED_ROWS * nx_max)
    if cfg_kw.get("ghost_capacity"):
        surface = float(ghosts.surface_elevation(depth, dp, probe.noslip))
    return _assemble(
        fluid=fluid, fluid_vel=vel_f, walls=bed, mass=RHO0 * dx * dz,
        depth=depth, slope=slope, rd=rd, dp=dp, length=length, sphere_diameter=sphere_diameter,
        cd=cd, nu=nu, wake=wake, g=GRAVITY, body_force=(0.0, 0.0), capacity=capacity,
        box=(length_max or length, -dz * (BED_ROWS - 1 + half), (depth_max or depth) * 1.5),
        dtype=dtype, cfg_kw=cfg_kw, surface=surface, datum=datum, stated_depth=stated,
        normal_gravity=normal_gravity,
    )


def film_solution(z, *, depth, slope, nu, dp, g=GRAVITY, noslip: bool = False):
    """The laminar film of the SPH geometry: u(z) = g sin(theta) (z_s z - z^2 / 2) / nu.

    Over the dummy wall (Config.wall = "dummy") the fluid rows of `film` sit at z = k dz,
    k = 1..n, dz = H / n; the no-slip plane is the top bed row z = 0 (zero-velocity dummies) and
    the stress-free surface is z_s = H + dz / 2, where the surface ghosts mirror the film
    (`ghosts.surface_elevation`). So the film that SPH solves is H + dz / 2 deep: its mean over
    the particle heights is what a converged run must hold (0.1813 m/s for H = 40 mm,
    S0 = 0.003, nu = 1e-4, d_p = 4 mm, against 0.157 = g S0 H^2 / (3 nu) for a film of depth H),
    and it tends to the continuum film as d_p -> 0. Over the no-slip wall (noslip=True) the
    no-slip plane is z = 0 midway between the first fluid and bed rows and z_s = H: the film of
    depth H itself, which the SPH geometry then is.
    """
    z_s = float(ghosts.surface_elevation(depth, dp, noslip))
    gx = g * np.sin(np.arctan(slope))
    return gx * (z_s * np.asarray(z) - 0.5 * np.asarray(z) ** 2) / nu


def film_mean_velocity(*, depth, slope, nu, dp, g=GRAVITY, noslip: bool = False):
    """The mean of `film_solution` over the fluid rows, z = k dz or (k - 1/2) dz (noslip): what
    the particles' mean U of a converged run is."""
    n = row_count(depth, dp)
    z = depth / n * (np.arange(1, n + 1) - (0.5 if noslip else 0.0))
    return float(np.mean(film_solution(z, depth=depth, slope=slope, nu=nu, dp=dp, g=g,
                                       noslip=noslip)))


def film(*, depth: float, slope: float, nu: float, dp: float, length: float | None = None,
         start: str = "analytic", jitter: float = 0.0, seed: int = 0,
         normal_gravity: float = 1.0, **cfg_kw) -> Scene:
    """A laminar film on a slope: the periodic channel with no turbulence model and no drag.

    Args:
      depth, slope, nu, dp: H [m], S0 [-], nu [m^2/s], d_p [m].
      length: L [m], default 2 H.
      start: "analytic" (the film of the SPH geometry, `film_solution`) or "rest".
      jitter, seed, normal_gravity: a disordered start, the bed-normal gravity's factor (see
        `channel`).
      **cfg_kw: further `Config` fields (scheme, integrator, cfl, ...).
    """
    if start not in ("analytic", "rest"):
        raise ValueError(f"start = {start!r}; expected 'analytic' or 'rest'")
    if nu <= 0:
        raise ValueError(f"nu = {nu} m^2/s must be positive")

    cfg_kw = {"turbulence": "none", "drag": False, **cfg_kw}
    noslip = Config(dp=dp, capacity=1, nx_cells=3, nz_cells=1, z_min=0.0,
                    **{"scheme": "consistent", **cfg_kw}).noslip

    def analytic(z):
        return film_solution(z, depth=depth, slope=slope, nu=nu, dp=dp, noslip=noslip)

    # (a film has no roughness zone: its depth is measured from the no-slip plane, datum bed)
    return channel(depth=depth, slope=slope, rd=0.5 * dp, dp=dp,
                   length=2.0 * depth if length is None else length, nu=nu,
                   velocity=analytic if start == "analytic" else None, jitter=jitter, seed=seed,
                   datum="bed", normal_gravity=normal_gravity, **cfg_kw)


def _assemble(*, fluid, fluid_vel, walls, mass, depth, slope, rd, dp, length, sphere_diameter,
              cd, nu, wake, g, body_force, capacity, box, dtype, cfg_kw, surface=None,
              datum=None, stated_depth=None, normal_gravity=1.0):
    n = len(fluid) + len(walls)
    capacity = n if capacity is None else int(capacity)
    if capacity < n:
        raise ValueError(f"capacity {capacity} is smaller than the {n} particles of the scene")
    length_box, z_lo, z_hi = box
    nx_cells, nz_cells, z_min = _grid_box(length_box, z_lo, z_hi, cfg_kw, dp)
    cfg = Config(dp=dp, capacity=capacity, nx_cells=nx_cells, nz_cells=nz_cells, z_min=z_min,
                 **cfg_kw)
    pos = np.zeros((capacity, 2))
    pos[:, 1] = z_min
    pos[: len(fluid)] = fluid
    pos[len(fluid) : n] = walls
    vel = np.zeros((capacity, 2))
    vel[: len(fluid)] = fluid_vel
    g_normal = g * np.cos(np.arctan(slope))
    if normal_gravity != 1.0:  # (`channel`: the rest of g_n cancelled by a body force)
        body_force = (body_force[0], body_force[1] + (1.0 - normal_gravity) * g_normal)
        g_normal = normal_gravity * g_normal
    rho = np.full(capacity, cfg.rho0)
    rho[:n] = hydrostatic_density(pos[:n, 1], depth=surface or depth, g_normal=g_normal,
                                  rho0=cfg.rho0, c0=cfg.sound_speed)
    kind = np.full(capacity, FLUID, np.int32)
    kind[len(fluid) : n] = BED
    active = np.arange(capacity) < n
    dtype = dtype or jnp.zeros(()).dtype
    state = State(jnp.asarray(pos, dtype), jnp.asarray(vel, dtype), jnp.asarray(rho, dtype))
    tags = Tags(jnp.asarray(kind), jnp.asarray(active))
    params = make_params(rd=rd, slope=slope, depth=depth, length=length, mass=mass, cd=cd,
                         sphere_diameter=sphere_diameter, nu=nu, wake=wake, g=g,
                         body_force=body_force, dtype=dtype)
    return Scene(state=state, tags=tags, params=params, cfg=cfg, n_particles=n, datum=datum,
                 depth=stated_depth)


def poiseuille(*, width: float, dp: float, length: float, body_force: float, nu: float,
               dtype=None, **cfg_kw) -> Scene:
    """Plane Poiseuille flow between two dummy-particle walls, driven by a body force along x.

    Over the dummy wall (Config.wall = "dummy"), wall rows (three each) sit at z = 0, -dz, -2dz
    and z = D, D + dz, D + 2dz, the fluid rows at z = k dz, k = 1..n - 1, with dz = D / n; over the
    no-slip wall (the consistent scheme's default) the fluid rows at (k - 1/2) dz, k = 1..n, and
    the wall rows half a row further out, so that the no-slip planes are z = 0 and z = D either
    way. No gravity, no turbulence, no drag. Steady solution: u(z) = f z (D - z) / (2 nu).
    """
    nx, nz = int(round(length / dp)), int(round(width / dp))
    dx, dz = length / nx, width / nz
    cfg_kw = {"turbulence": "none", "drag": False, **cfg_kw}
    probe = Config(dp=dp, capacity=1, nx_cells=3, nz_cells=1, z_min=0.0, **cfg_kw)
    half = 0.5 if probe.noslip else 0.0
    fluid = _lattice(nx, dx, dz * (np.arange(1, nz + (1 if half else 0)) - half))
    walls = np.concatenate([_lattice(nx, dx, -dz * (np.arange(BED_ROWS) + half)),
                            _lattice(nx, dx, width + dz * (np.arange(BED_ROWS) + half))])
    return _assemble(
        fluid=fluid, fluid_vel=np.zeros_like(fluid), walls=walls, mass=RHO0 * dx * dz,
        depth=width, slope=0.0, rd=0.5 * dp, dp=dp, length=length, sphere_diameter=dp,
        cd=0.0, nu=nu, wake=0.0, g=0.0, body_force=(body_force, 0.0), capacity=None,
        box=(length, -dz * (BED_ROWS - 1 + half), width + dz * (BED_ROWS - 1 + half)),
        dtype=dtype, cfg_kw=cfg_kw,
    )


def slab(*, thickness: float, dp: float, length: float, velocity: np.ndarray | None = None,
         nu: float = NU0, dtype=None, **cfg_kw) -> Scene:
    """A free slab of fluid, periodic in x, no walls, no gravity, no drag (for conservation tests).

    Args:
      velocity: optional initial velocities [n, 2] of the slab's particles.
    """
    nx, nz = int(round(length / dp)), int(round(thickness / dp))
    dx, dz = length / nx, thickness / nz
    fluid = _lattice(nx, dx, dz * (np.arange(nz) + 0.5))
    vel = np.zeros_like(fluid) if velocity is None else np.asarray(velocity)
    cfg_kw = {"drag": False, **cfg_kw}
    return _assemble(
        fluid=fluid, fluid_vel=vel, walls=np.zeros((0, 2)), mass=RHO0 * dx * dz,
        depth=thickness, slope=0.0, rd=0.5 * dp, dp=dp, length=length, sphere_diameter=dp,
        cd=0.0, nu=nu, wake=0.0, g=0.0, body_force=(0.0, 0.0), capacity=None,
        box=(length, -thickness, 2.0 * thickness), dtype=dtype, cfg_kw=cfg_kw,
    )
