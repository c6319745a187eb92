"""The open channel scene: a channel with inflow/outflow buffers at its ends (`open_channel`;
the hook that runs them is `inflow_outflow.InflowOutflow`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from jaxsph import ghosts, kernels
from jaxsph.boundaries.inflow_outflow import CANDIDATE_MARGIN, LAYERS, InflowOutflow
from jaxsph.datum import Datum
from jaxsph.physics.pressure import hydrostatic_density
from jaxsph.scenes import BED_ROWS, Scene, check_channel
from jaxsph.state import (
    BED,
    FLUID,
    GRAVITY,
    INFLOW,
    NU0,
    OUTFLOW,
    RHO0,
    Config,
    State,
    Tags,
    make_params,
    row_count,
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class OpenChannel(Scene):
    """A `Scene` with inflow/outflow ends; `simulate` picks up its `boundary`."""

    boundary: InflowOutflow
    n_fluid: int  # fluid particles at the start
    spare: int  # inactive slots at the start


def default_spare(*, rows: int, n_fluid: int) -> int:
    """Spare (inactive) slots of an open channel.

    The active count is constant except for the fluid and outflow particles (each inflow
    crossing spawns exactly one new inflow particle, and spawns use only slots free before the
    step). Over a run the fluid count can grow by what a rising free surface or denser fluid
    holds, bounded here by 5 % of it (Config.density_bound stops a run whose density drifts more),
    and the outflow buffer, normally LAYERS * rows particles, can hold twice as many if the
    outlet flow is half as fast as where the particles crossed the outlet line. So
    LAYERS * rows + 5 % of the fluid + one column for the spawns of one step suffices for any
    run that stays within the density bound; more is flagged (status.BUFFER_EXHAUSTED).
    """
    return LAYERS * rows + int(np.ceil(0.05 * n_fluid)) + rows


def open_channel(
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
    spare: int | None = None,
    vertical: bool = False,
    bed_ends: bool = True,
    outlet: str | None = None,
    interpolation: str | None = None,
    scheme: str = "consistent",
    source: str | None = None,
    dtype=None,
    datum=None,
    **cfg_kw,
) -> OpenChannel:
    """A uniform open channel with inflow/outflow buffer ends (spec section 5).

    The fluid fills 0 <= x < L on the lattice of `scenes.channel` (n_x = round(L / d_p) columns
    at x = (i + 1/2) dx, rows at z = k dz). Three INFLOW columns sit at x = -dx/2, -3dx/2,
    -5dx/2 and three OUTFLOW columns at L + dx/2, L + 3dx/2, L + 5dx/2, on the fluid rows. The
    three bed rows run LAYERS + ceil(2h / dx) columns beyond each end, so that every buffer
    particle has full bed support.

    Args:
      depth, slope, rd, dp: H [m] (above the datum), S0 [-], R_d [m], d_p [m]; the fluid fills
        the model's depth D = datum.model_depth(H, R_d) (`jaxsph.datum`, as `scenes.channel`).
      length: fluid length L [m], default 4 D (Params.length; not a period here).
      sphere_diameter, cd, nu, wake: d_s [m], C_d, nu_0 [m^2/s], Coles' Pi.
      velocity: initial streamwise velocity u(z) [m/s] of fluid and buffer (None: at rest).
      spare: inactive slots for spawns (default: `default_spare`).
      vertical: inflow particles also move along z (see `InflowOutflow`).
      bed_ends: the bed under the buffers copies the bed density just inside (see
        `InflowOutflow`; False leaves it to Eq. 16, which drifts).
      outlet: what the outflow particles take (`InflowOutflow.outlet`); default "cross" with
        the consistent scheme, the spec's "frozen" with k17 (see the module docstring).
      interpolation: the probes' kernel average (`InflowOutflow.interpolation`); default "row"
        with the consistent scheme, the spec's "shepard" with k17.
      scheme: "consistent" (default; `Config.scheme`): the periodic channel's scheme, with
        surface ghosts over the fluid and both buffers and the extrapolated bed; or "k17",
        the reference study's scheme with dynamic dummy particles and `bed_ends`.
      source: where the inflow probes read the fluid (`InflowOutflow.source`); default
        "outlet" with the consistent scheme, the spec's "inlet" with k17.
      dtype: float dtype of the arrays (default: JAX's default float).
      datum: where H is referred ("crest", the default, or "bed"; `jaxsph.datum.Datum`).
      **cfg_kw: further `Config` fields (turbulence, sound_speed, cfl, dt, integrator, ...).
    """
    datum = Datum.of(datum)
    check_channel(depth=depth, slope=slope, rd=rd, dp=dp, sphere_diameter=sphere_diameter,
                  length=length, datum=datum)
    stated = float(depth)
    depth = float(datum.model_depth(stated, rd))
    length = 4.0 * depth if length is None else length
    if "periodic" in cfg_kw or "x_min" in cfg_kw:
        raise ValueError("open_channel sets periodic=False and x_min itself")
    nx, nzf = int(round(length / dp)), row_count(depth, dp)
    dx, dz = length / nx, depth / nzf
    rows = dz * np.arange(1, nzf + 1)
    cfg_kw = {**cfg_kw, "scheme": scheme}
    if scheme == "consistent":
        # the open channel keeps the dummy wall's layout and the near-bed discretisation its
        # runs were measured with (issue 15); the periodic channel's no-slip wall is not ported
        cfg_kw = {"wall": "dummy", "sps": "divergence", "drag_points": 1, **cfg_kw}
    spec_method = scheme != "consistent"  # (k17: the reference study's buffers throughout)
    source = source or ("inlet" if spec_method else "outlet")
    outlet = outlet or ("frozen" if spec_method else "cross")
    interpolation = interpolation or ("shepard" if spec_method else "row")
    probe_cfg = Config(dp=dp, capacity=1, nx_cells=3, nz_cells=1, z_min=0.0, periodic=False,
                       **cfg_kw)
    if probe_cfg.consistent:
        # surface ghosts over the fluid and both buffers (ghosts.py); the extrapolated bed sets
        # the density under the buffers from the buffer particles, so bed_ends is not needed
        cfg_kw.setdefault("ghost_capacity", ghosts.ghost_slots(nx + 2 * LAYERS, probe_cfg))
        bed_ends = bed_ends and not probe_cfg.bed_extrapolated
    h, cut = probe_cfg.h, probe_cfg.cutoff
    ext = LAYERS + int(np.ceil(kernels.SUPPORT * h / dx))

    def columns(i0, i1, zs):
        xs = (np.arange(i0, i1) + 0.5) * dx
        xx, zz = np.meshgrid(xs, np.asarray(zs), indexing="xy")
        return np.stack([xx.ravel(), zz.ravel()], -1)

    fluid = columns(0, nx, rows)
    inflow = columns(-LAYERS, 0, rows)
    outflow = columns(nx, nx + LAYERS, rows)
    bed = columns(-ext, nx + ext, -dz * np.arange(BED_ROWS))
    moving = np.concatenate([fluid, inflow, outflow])
    n_fluid = len(fluid)
    n = len(moving) + len(bed)
    spare = default_spare(rows=nzf, n_fluid=n_fluid) if spare is None else int(spare)
    if spare < nzf:
        raise ValueError(f"spare = {spare} slots is fewer than one column ({nzf} rows) of spawns")
    capacity = n + spare

    # the grid box: the bed's extent in x, the channel's in z (as scenes._grid_box)
    x_min = -ext * dx
    x_max = (nx + ext) * dx
    nx_cells = int(np.ceil((x_max - x_min) / cut))
    z_lo, z_hi = -dz * (BED_ROWS - 1), 1.5 * depth
    z_min = z_lo - cut
    nz_cells = int(np.ceil((z_hi + cut - z_min) / cut))
    cfg = Config(dp=dp, capacity=capacity, nx_cells=nx_cells, nz_cells=nz_cells, z_min=z_min,
                 periodic=False, x_min=x_min, **cfg_kw)

    pos = np.zeros((capacity, 2))
    pos[:, 0], pos[:, 1] = x_min, z_min  # parked inactive slots
    pos[: len(moving)] = moving
    pos[len(moving) : n] = bed
    vel = np.zeros((capacity, 2))
    if velocity is not None:
        vel[: len(moving), 0] = np.asarray(velocity(moving[:, 1]), float)
    g_normal = GRAVITY * np.cos(np.arctan(slope))
    rho = np.full(capacity, cfg.rho0)
    # P = 0 on the surface ghosts' mirror plane z_s (as scenes.channel), else at z = H
    surface = float(ghosts.surface_elevation(depth, dp)) if cfg.ghost_capacity else depth
    rho[:n] = hydrostatic_density(pos[:n, 1], depth=surface, g_normal=g_normal, rho0=cfg.rho0,
                                  c0=cfg.sound_speed)
    kind = np.full(capacity, OUTFLOW, np.int32)  # inactive slots: the kind is irrelevant
    kind[:n_fluid] = FLUID
    kind[n_fluid : n_fluid + len(inflow)] = INFLOW
    kind[n_fluid + len(inflow) : len(moving)] = OUTFLOW
    kind[len(moving) : n] = BED
    active = np.arange(capacity) < n

    dtype = dtype or jnp.zeros(()).dtype
    state = State(jnp.asarray(pos, dtype), jnp.asarray(vel, dtype), jnp.asarray(rho, dtype))
    tags = Tags(jnp.asarray(kind), jnp.asarray(active))
    params = make_params(rd=rd, slope=slope, depth=depth, length=length, mass=RHO0 * dx * dz,
                         cd=cd, sphere_diameter=sphere_diameter, nu=nu, wake=wake, dtype=dtype)
    # fluid within 2h of the probe line, at CANDIDATE_MARGIN times the lattice number density,
    # up to the grid's top
    strip = 2.0 * kernels.SUPPORT * h * (cfg.z_max - 0.0)
    n_cand = int(np.ceil(CANDIDATE_MARGIN * strip / (dx * dz)))
    boundary = InflowOutflow(dx=dx, h=h, probe_offset=0.5 * dp, n_inflow=len(inflow),
                             n_candidates=n_cand, vertical=vertical,
                             bed_rows=tuple(float(-dz * k) for k in range(BED_ROWS)),
                             bed_ends=bed_ends, outlet=outlet, n_outflow=2 * len(outflow),
                             interpolation=interpolation, source=source, dz=dz)
    return OpenChannel(state=state, tags=tags, params=params, cfg=cfg, n_particles=n,
                       datum=datum, depth=stated, boundary=boundary, n_fluid=n_fluid,
                       spare=spare)
