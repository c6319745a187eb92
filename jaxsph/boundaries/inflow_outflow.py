"""Inflow/outflow buffer boundaries with fixed-size arrays (spec section 5; the paper's 2.3.1).

    from jaxsph.boundaries import FluxObserver, flux_balance, open_channel
    scene = open_channel(depth=0.04, slope=0.004, rd=0.012, dp=0.004, velocity=u_of_z)
    res = simulate(scene, duration=1.0, observer=FluxObserver())   # picks up scene.boundary
    flux_balance(res)                                               # volume flux in vs out

Layout along x (dx the lattice spacing, L the fluid length, Params.length):

    bed ... | inflow x3 | fluid 0 <= x < L | outflow x3 | ... bed
            -3dx        0 (inlet line)     L (outlet)   L + 3dx (outlet threshold)
            (inlet threshold)

The governing equations are not solved for buffer particles (compute_rates gives them no rates
and the step does not move them), but they are neighbours of the fluid and the bed. The hook
`InflowOutflow.apply`, called after every predictor-corrector step, does the rest:

- Inlet: each INFLOW particle takes the Shepard-normalised kernel average of the FLUID velocity and
  density at a probe point at its elevation, d_p/2 inside the inlet line, and moves with that
  velocity. One that reaches x >= 0 becomes FLUID, and a new INFLOW particle with the same velocity
  and density appears at x - 3 dx (the threshold line plus the overshoot), in a recycled inactive
  slot. Nothing prescribes a velocity: the inlet copies what the fluid just inside it does.
- Outlet: a FLUID particle that reaches x >= L becomes OUTFLOW; its velocity and density are then
  frozen and it moves with them; once at x >= L + 3 dx its slot is freed (active = False).

Slots are recycled by rank: the k-th inflow particle to cross in a step takes the k-th slot that
was inactive when the step began (a cumulative sum over the crossings, `jnp.nonzero` with a static
size over the free slots). Slots freed in a step are reused from the next step on, so a slot never
changes role twice in one step (which keeps the flux bookkeeping of `FluxObserver` exact).

Measured on the 4 mm test channel (H = 40 mm, S0 = 0.004, R_d = 12 mm, c0 = 10 m/s, float32),
started from the log law of the bulk velocity 0.2712 m/s (lattice mean 0.285 m/s), 4 s:
- the paper's check holds: volume flux in and out differ by 0.03 % over the run (2739 particles
  in, 2740 out) and by 0.15 % over its last 3 s; the active count stays within 605..625 of 616;
- the station means at 0.25, 0.5, 0.75 L (last 3 s) differ by 0.60 %;
- but the open channel does not develop like the periodic one: its mean velocity fell only to
  0.267 m/s at t = 3 s where the periodic channel of the same scene fell to 0.210 m/s (and still
  falls). The zero-gradient ends leave the free-surface level at the outlet free; the surface
  draws down by 0.3 to 1 mm towards the outlet (the inflow rows pin it at H at the inlet). A
  drop of 0.4 mm over L is a surface slope of 60 % of S0, about what the velocity excess needs
  against a friction growing as u^2 (an estimate, not a measurement). So over such runs the
  open channel is a gradually varied flow, not the uniform flow of the periodic channel.

Scheme "consistent" (the default, issue 15): the surface ghosts mirror the buffer particles too,
the extrapolated bed under the buffers is fed by them (`bed_ends` is then not needed), and the
hydrostatic start puts P = 0 on the mirror plane. Its buffers depart from the spec's, on the
evidence in docs/results.md ("Open ends with the consistent scheme"):
- the probes read the probe's own particle row (interpolation="row"), not the Shepard average,
  whose one-sided sums at the bed and the surface bias the inflow density of the hydrostatic
  column: a frictionless plug gained 8.5 % in 1 s with Shepard probes and kept its speed within
  1 % with row probes;
- the inflow reads the fluid just inside the outlet (source="outlet") and the outflow the fluid
  just inside the inlet (outlet="cross"), every step, so the two ends are coupled as a periodic
  channel's are; nothing is prescribed. Over 90 s of S004H50 this was the only closure measured
  that met the study's three checks and held U within 5 % of the periodic channel (4 % above
  it). The local closures settle 4 to 11 % below it: an inlet that copies the fluid it has just
  fed has no knowledge of the uniform flow (at L = 8 H it did no better), and a probed outlet
  (outlet="probe") fed by its own fluid blew up within 1 s of a start from rest at the outlet's
  surface corner. Like the flat mirror surface, the cross closure assumes a uniform flow.
- a probed buffer particle never moves upstream (its velocity, which the fluid sees, may point
  upstream; the motion is clipped at zero), so that backflow at an end cannot carry the buffer
  into the fluid.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxsph import kernels, status
from jaxsph.state import (
    BED,
    FLUID,
    INFLOW,
    OUTFLOW,
    State,
    Tags,
)

LAYERS = 3  # buffer layers at each end (spec section 5)
INTERPOLATIONS = ("shepard", "linear", "row")
OUTLETS = ("frozen", "probe", "cross")
# Shepard denominators below this (a probe above the free surface, with almost no fluid in its
# support) leave an inflow particle's velocity and density as they were.
MIN_COVERAGE = 0.05
# The probe pre-selection holds up to this many times the lattice number density of fluid
# particles in its strip; more is impossible without breaking weak compressibility.
CANDIDATE_MARGIN = 1.3


@dataclasses.dataclass(frozen=True)
class InflowOutflow:
    """The open-boundary hook of `integrate.make_chunk` (frozen, hashable, static).

    Attributes:
      dx: buffer layer spacing along x [m]; the threshold lines are LAYERS * dx beyond the
        inlet (x = 0) and outlet (x = Params.length) lines.
      h: smoothing length of the probe kernel [m] (Config.h).
      probe_offset: the probe points sit at x = probe_offset, d_p / 2 inside the inlet line [m].
      n_inflow: static size of the inflow set (LAYERS * rows); one spawn per crossing keeps it.
      n_candidates: static size of the fluid pre-selection near the probes.
      vertical: whether inflow particles also move along z with their probed w (see below).
      bed_rows: elevations of the bed rows [m] (static), for `bed_ends`.
      bed_ends: copy the bed density into the bed under and beyond the buffers (see below).
      outlet: "frozen" (the spec: an outflow particle keeps the velocity and density it had
        when it crossed the outlet line), "probe" (each step it takes the kernel average of
        the fluid at its elevation, d_p/2 inside the outlet line, as the inlet does; see below)
        or "cross" (the same average d_p/2 inside the inlet line: with source="outlet" the two
        buffers then couple the ends as a periodic channel does).
      n_outflow: static bound on the outflow count, for an outlet other than "frozen".
      interpolation: "shepard" (the spec), "linear" (first-order moving least squares, exact
        for a linear field) or "row" (the probe's own particle row only, |z_b - z| < dz / 2,
        weighted by the kernel along x: exact for a layered flow on the lattice); see
        `kernel_average`.
      dz: the lattice's row spacing [m] (for interpolation="row").
      source: "inlet" (the spec: the probes sit d_p/2 inside the inlet line) or "outlet" (they
        sit d_p/2 inside the outlet line, at the inflow particles' elevations: the inlet is fed
        what leaves the channel, a recycling inlet; see below).

    **Choice (inflow motion):** by default the inflow particles take the full probed velocity
    (u, w), which the fluid sees through the pair terms, but move only along x, so each inflow
    row keeps its lattice elevation and the inlet keeps injecting rows at the lattice elevations
    ("a new inflow particle ... appears at the inlet threshold line at that elevation"). With
    vertical=True they move with (u, w); their elevations then wander over a long run.

    **Choice (bed under the buffers):** the bed particles at x < 0 and x >= L take, every step,
    the density of the bed just inside the fluid domain (the Shepard-normalised kernel average of
    the bed particles with 0 <= x < L onto the bed row's point at x = d_p/2, respectively
    x = L - d_p/2): a zero-gradient condition, as the inflow particles get for the fluid. Left to
    Eq. 16, their densities drift without bound, because the continuity equation does not see
    particles appear (at the inlet threshold) or disappear (at the outlet threshold): measured on
    the 4 mm test channel after 0.3 s, the bed density was 15 kg/m^3 low under the inlet end and
    15 kg/m^3 high under the outlet end, and the high bed pressure near the outlet (up to 2.5 rho g
    H) lifted the free surface there by 1 mm and slowed the outlet flow by 7 %. Bed particles with
    0 <= x < L never see a spawn or a removal (both happen 3 dx > 2h beyond the ends), so they
    keep Eq. 16.

    On the outlet options (measured, 4 mm test channel, c0 = 10 m/s, 0.8 s from the log law):
    with the frozen outlet the outflow buffer remembers the velocity the flow had when it
    crossed, and the pressure keeps the fluid just upstream at that velocity (continuity turns
    any velocity mismatch into a pressure jump within a few steps), so during the start-up
    transient the outlet region hardly decelerates; the station means differed by 1.5 %. With
    outlet="probe" they differed by 1.1 %. Both lowered the free surface towards the outlet by
    about 1 mm (2.5 % of H) over L.
    """

    dx: float
    h: float
    probe_offset: float
    n_inflow: int
    n_candidates: int
    vertical: bool = False
    bed_rows: tuple[float, ...] = ()
    bed_ends: bool = True
    outlet: str = "frozen"
    n_outflow: int = 0
    interpolation: str = "shepard"
    source: str = "inlet"
    dz: float = 0.0

    def __post_init__(self):
        if self.source not in ("inlet", "outlet"):
            raise ValueError(f"unknown source {self.source!r}; expected one of 'inlet', 'outlet'")
        if self.outlet not in OUTLETS:
            raise ValueError(f"unknown outlet {self.outlet!r}; expected one of"
                             f" {', '.join(map(repr, OUTLETS))}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"unknown interpolation {self.interpolation!r}; expected one of"
                             f" {', '.join(map(repr, INTERPOLATIONS))}")
        if self.interpolation == "row" and self.dz <= 0:
            raise ValueError("interpolation='row' needs dz, the row spacing of the lattice")
        if self.outlet != "frozen" and self.n_outflow < 1:
            raise ValueError(f"outlet={self.outlet!r} needs n_outflow, a bound on the outflow"
                             " count")

    @property
    def forward_only(self) -> bool:
        """Whether the buffer particles' motion is clipped at zero upstream: with a probed
        outlet (any but the spec's frozen one; see the module docstring)."""
        return self.outlet != "frozen"

    def motion(self, vel):
        """The velocity [M, 2] a probed buffer particle moves with, from the velocity `vel` it
        carries: along x only unless `vertical`, and with `forward_only` never upstream (where
        the fluid at an end flows back, moving with it would carry the buffer into the fluid: a
        channel started from rest blew up within 1.2 s). The carried velocity, which the fluid
        sees, is not clipped."""
        mv = vel if self.vertical else vel * jnp.array([1.0, 0.0], vel.dtype)
        if self.forward_only:
            mv = mv.at[:, 0].set(jnp.maximum(mv[:, 0], 0.0))
        return mv

    def line_inside(self, end: str, length):
        """The probe line d_p/2 inside the "inlet" (x = 0) or "outlet" (x = L) line [m]."""
        return self.probe_offset if end == "inlet" else length - self.probe_offset

    def probe(self, state: State, tags: Tags, params, probe_z):
        """Kernel average of the FLUID at the inflow probes (see `kernel_average`)."""
        fluid = tags.active & (tags.kind == FLUID)
        x0 = self.line_inside(self.source, params.length)
        return self.kernel_average(state, params, fluid, x0, probe_z, self.n_candidates)

    def kernel_average(self, state: State, params, select, x0, probe_z, size):
        """Kernel average of the velocity and density of `select` at the probes.

        Shepard (the spec): u(r) = sum_b V_b u_b W(r - r_b) / sum_b V_b W(r - r_b), V_b = m / rho_b,
        and rho(r) = sum_b m W(r - r_b) / sum_b V_b W(r - r_b) (the Shepard density filter's form),
        with the spec's kernel and h, at r = (x0, probe_z). Near the bed and the free surface the
        support is one-sided and the Shepard average is biased by the field's gradient: on the
        initial log-law lattice of the 4 mm channel the lowest row's probe reads u 13 % high.
        "linear" fits f ~ a + b (x_b - x0) + c (z_b - z) with the same weights and takes a
        (0.1 % there); where the fit is ill-conditioned it falls back to Shepard. "row" averages
        only the particles within dz / 2 of the probe's elevation, weighted by W(|x_b - x0|):
        on the lattice it returns each row's own value, where both kernel averages smooth a
        curved profile across rows (on the lattice column of S004H50 at 4 mm the Shepard probe
        reads the rows 1.5 % high and low in turn, the bed row 14.6 % high).

        Only the selected particles within 2h of the probe line are gathered, into `size` slots,
        so the sum is [n_probe, size] instead of [n_probe, N].

        Args:
          select: bool [N], the particles averaged over.
          x0: abscissa of the probe line [m] (scalar, may be traced).
          probe_z: elevations [P] of the probes.
          size: static bound on the selected particles within 2h of the line.

        Returns:
          vel [P, 2], rho [P], coverage [P] (the Shepard denominator), and an overflow flag
          (True if the pre-selection was too small, so some fluid was left out).
        """
        n = state.rho.shape[0]
        pos, vel, rho = state
        reach = kernels.SUPPORT * self.h
        near = select & (jnp.abs(pos[:, 0] - x0) < reach)
        cand = jnp.nonzero(near, size=size, fill_value=n)[0]
        overflow = jnp.sum(near) > size
        ok = cand < n
        c = jnp.minimum(cand, n - 1)
        rx = x0 - pos[c, 0]  # [M]
        rz = probe_z[:, None] - pos[c, 1][None, :]  # [P, M]
        if self.interpolation == "row":  # the probe's own row only, weighted along x
            r = jnp.broadcast_to(jnp.abs(rx)[None, :], rz.shape)
            ok = ok[None, :] & (jnp.abs(rz) < 0.5 * self.dz)
        else:
            r = jnp.sqrt(rx[None, :] ** 2 + rz**2)
            ok = ok[None, :]
        wgt = jnp.where(ok, kernels.w(r, self.h), 0.0)
        vol = params.mass / rho[c]
        den = wgt @ vol
        safe = jnp.where(den > 0, den, 1.0)
        u = (wgt @ (vol[:, None] * vel[c])) / safe[:, None]
        rho_p = params.mass * jnp.sum(wgt, -1) / safe
        if self.interpolation == "linear":
            # first-order (moving least squares) fit f ~ a + b dx + c dz, weights V_b W; exact for
            # linear fields, so free of the one-sided-support bias of the Shepard average
            a = wgt * vol[None, :]  # [P, M]
            phi = jnp.stack([jnp.ones_like(rz), jnp.broadcast_to(-rx[None, :], rz.shape),
                             -rz], -1) / jnp.asarray([1.0, self.h, self.h], rz.dtype)  # [P, M, 3]
            mom = jnp.einsum("pm,pmi,pmj->pij", a, phi, phi)
            f = jnp.concatenate([vel[c], rho[c][:, None]], -1)  # [M, 3]
            rhs = jnp.einsum("pm,pmi,mk->pik", a, phi, f)
            det = jnp.linalg.det(mom)
            well = det > 1e-3 * safe**3
            mom = jnp.where(well[:, None, None], mom, jnp.eye(3, dtype=mom.dtype))
            sol = jnp.linalg.solve(mom, rhs)[:, 0, :]  # [P, 3]
            u = jnp.where(well[:, None], sol[:, :2], u)
            rho_p = jnp.where(well, sol[:, 2], rho_p)
        return u, rho_p, den, overflow

    def apply(self, state: State, tags: Tags, params, dt):
        """Moves the buffer particles and changes particles' roles after one step.

        Args:
          state: the state after the step (fluid at t + dt, buffer particles still at t).
          tags: the tags before the hook (kind int32 [N], active bool [N]).
          params: traced parameters (Params.length is the outlet line).
          dt: the step's time step (0 once a scene has finished: then nothing moves or changes).

        Returns:
          (state, tags, flags, moved): flags int32 (status.BUFFER_EXHAUSTED if a spawn found no
          free slot or the probe pre-selection overflowed), moved bool [N] the spawned slots.
        """
        n = state.rho.shape[0]
        pos, vel, rho = state
        kind, active = tags
        length = params.length

        # --- inlet: probe, move, convert, spawn
        inflow = active & (kind == INFLOW)
        ii = jnp.nonzero(inflow, size=self.n_inflow, fill_value=n)[0]
        has = ii < n
        i = jnp.minimum(ii, n - 1)
        p_in = pos[i]
        u_p, rho_p, cover, overflow = self.probe(state, tags, params, p_in[:, 1])
        good = cover > MIN_COVERAGE
        v_in = jnp.where(good[:, None], u_p, vel[i])
        r_in = jnp.where(good, rho_p, rho[i])
        p_in = p_in + dt * self.motion(v_in)
        crossed = has & (p_in[:, 0] >= 0.0)

        # each crossing takes the next slot that was free when the step began
        rank = jnp.cumsum(crossed) - 1
        free = jnp.nonzero(~active, size=self.n_inflow, fill_value=n)[0]
        target = jnp.where(crossed, free[jnp.clip(rank, 0, self.n_inflow - 1)], n)
        exhausted = jnp.any(crossed & (target >= n))
        spawn_pos = p_in - jnp.array([LAYERS * self.dx, 0.0], p_in.dtype)

        # --- outlet: convert, move the old buffer with frozen velocity, remove past the threshold
        x = pos[:, 0]
        outflow = active & (kind == OUTFLOW)
        leaving = active & (kind == FLUID) & (x >= length)
        if self.outlet != "frozen":
            oi = jnp.nonzero(outflow, size=self.n_outflow, fill_value=n)[0]
            o = jnp.minimum(oi, n - 1)
            fluid_now = active & (kind == FLUID)
            end = "outlet" if self.outlet == "probe" else "inlet"  # ("cross": the other end)
            u_o, rho_o, cov_o, ovf_o = self.kernel_average(
                state, params, fluid_now, self.line_inside(end, length), pos[o, 1],
                self.n_candidates)
            good_o = cov_o > MIN_COVERAGE
            vel = vel.at[oi].set(jnp.where(good_o[:, None], u_o, vel[o]), mode="drop")
            rho = rho.at[oi].set(jnp.where(good_o, rho_o, rho[o]), mode="drop")
            overflow = overflow | ovf_o | (jnp.sum(outflow) > self.n_outflow)
            mv = self.motion(vel)
        else:
            mv = vel
        pos = jnp.where(outflow[:, None], pos + dt * mv, pos)
        kind = jnp.where(leaving, OUTFLOW, kind)
        gone = (outflow | leaving) & (pos[:, 0] >= length + LAYERS * self.dx)
        active = active & ~gone

        # --- write the inlet back (disjoint slots: ii were inflow, targets were inactive)
        pos = pos.at[ii].set(p_in, mode="drop")
        vel = vel.at[ii].set(v_in, mode="drop")
        rho = rho.at[ii].set(r_in, mode="drop")
        kind = kind.at[ii].set(jnp.where(crossed, FLUID, INFLOW).astype(kind.dtype), mode="drop")
        pos = pos.at[target].set(spawn_pos, mode="drop")
        vel = vel.at[target].set(v_in, mode="drop")
        rho = rho.at[target].set(r_in, mode="drop")
        kind = kind.at[target].set(INFLOW, mode="drop")
        active = active.at[target].set(True, mode="drop")
        moved = jnp.zeros(n, bool).at[target].set(True, mode="drop")

        if self.bed_ends and self.bed_rows:
            rho = self.bed_end_density(State(pos, vel, rho), Tags(kind, active), params)

        flags = (jnp.where(exhausted, status.BUFFER_EXHAUSTED, 0)
                 | jnp.where(overflow, status.PROBE_OVERFLOW, 0)).astype(jnp.int32)
        return State(pos, vel, rho), Tags(kind, active), flags, moved

    def bed_end_density(self, state: State, tags: Tags, params):
        """rho [N] with the bed at x < 0 (x >= L) set to the bed's density at x = d_p/2
        (L - d_p/2), row by row (the **Choice** in the class docstring)."""
        pos, rho = state.pos, state.rho
        length = params.length
        x = pos[:, 0]
        bed = tags.active & (tags.kind == BED)
        inside = bed & (x >= 0.0) & (x < length)
        rows = jnp.asarray(self.bed_rows, rho.dtype)
        # bed particles within 2h of a probe line: 4h / dx + 1 columns of len(rows) rows
        size = (int(np.ceil(2.0 * kernels.SUPPORT * self.h / self.dx)) + 1) * len(self.bed_rows)
        half = self.probe_offset  # d_p / 2
        _, rho_in, _, _ = self.kernel_average(state, params, inside, half, rows, size)
        _, rho_out, _, _ = self.kernel_average(state, params, inside, length - half, rows, size)
        row = jnp.argmin(jnp.abs(pos[:, 1:2] - rows[None, :]), axis=1)
        rho = jnp.where(bed & (x < 0.0), rho_in[row], rho)
        return jnp.where(bed & (x >= length), rho_out[row], rho)
