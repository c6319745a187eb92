"""Ensembles of long 2D runs: the particle solver's steady flow at given R_d, with its spread.

    settings = EnsembleSettings(dp=0.004, duration=8.0, window=4.0, members=3)
    stage = run_ensemble(specs, settings, workdir="out/stage_1")   # specs: ChannelSpec list
    stage.u_at(i, z)          # member-mean velocity of channel i at elevations z [m/s]
    stage.bulk                # [channels, members] time-averaged U of each member [m/s]

Every (channel, member) is one periodic channel, `columns` particle columns long (or
`length_over_h` H), started from the SPH lattice column's steady profile at its R_d
(`init="column"`). The members of a channel differ
only by a tiny random displacement of the fluid particles (`noise` d_p along each axis, seeded
by the member's index), so the spread of their results measures how much of an answer depends
on the particle arrangement rather than on R_d.

**Length (Choice).** A uniform flow needs no long channel: `columns` = 10 particle columns
(L = 10 d_p, a little over 3 neighbour cutoffs, the fewest the cell grid allows being 9) instead of
2 H. Measured (`benchmarks/domain_length.py`, results/domain_length.txt; d_p = 4 mm, 30 s from
the column start): S002H60 at 30 (= 2 H), 15 and 10 columns ends at U = 0.21172, 0.21172 and
0.21172 m/s with the members' 0.01 d_p displacement, and at 0.21172 and 0.21126 (-0.22 %) at 30
and 10 columns from a 0.3 d_p disordered start; S004H40 at 20 and 10 columns 0.27587 and 0.27587.
Over the twelve tests at 4 mm it is 2410 particles per member set instead of 8660.

**Buckets.** Channels of different depths have different particle counts, and a batch is
padded to its largest member. The channels are sorted by size and cut into `buckets` groups of
consecutive sizes, the cuts chosen to minimise the padded slots (an exact search over the cut
points). Each bucket is one compiled batch of all its channels' members
(`jaxsph.batch.over_members`: one member after the other on a CPU, vectorised on an
accelerator); the padding waste is reported.

**Sound speed (Choice).** c_0 = max(6 m/s, 10 u_max) (u_max the largest velocity of the
bucket's column starts; one compiled batch has one c_0), and the bed-normal gravity scaled by
(c_0 / 16 m/s)^2 (`scenes.channel`'s normal_gravity), so that the hydrostatic compression
rho_0 g_n D / c_0^2 is that of the reference study's c_0 = 16 m/s. The leapfrog's step is
C h / (c_0 + u_max), so this runs 2.2 to 2.6 times fewer steps than c_0 = 16. Measured
(`benchmarks/calibration_cost.py`, `benchmarks/diagnostics/sound_speed_bias.py`, d_p = 4 mm,
docs/results.md "The 2D calibration's cost"): with full gravity a lower c_0 slows the flow by
0.24 to 0.31 % at 8 m/s and 0.85 to 0.90 % at 5 (S002H60, S004H100), in proportion to
1/c_0^2, not the time step (the same at C = 0.5); with the gravity scaled it does not
(S002H60 at 8 m/s: -0.003 %, S004H100 at 7 m/s, 10 u_max: -0.001 %), since in a uniform
flow the bed-normal gravity only sets the hydrostatic pressure. Below about 5 m/s the flow
departs again at C = 1 (S002H60 at 4 m/s: +0.4 %; 3 m/s: +2.3 %) but not at C = 0.5 (4 m/s:
-0.006 %): a time-step limit near dt = 1 ms at d_p = 4 mm, of a cause not found; hence the
floor (dt 0.77 ms at 4 mm).

**Run length (Choice).** The default 8 s, averaged over its last 4 s, and each member's window
averages corrected to the asymptote of an exponential fitted to its U(t) (`asymptote`; its
uncertainty goes into the search's interval). From the column start the 2D flow relaxes by 0.04
to 0.5 % with e-folding times of 2.4 to 13 s; measured on the 30 s runs' series cut at 8 s, the
estimate of the asymptote is within 2.4e-4 of the 25 to 30 s mean for the twelve tests' 36
members at c_0 = 10 m/s (the raw 4 s window: up to 1.6e-3), and 4.1e-4 at 5 m/s with full
gravity, the largest relaxation seen. The earlier choice (30 s, last 5 s, no fit) rested on the
long runs of the consistent scheme: at 30 s all twelve tests were within 0.03 % of their U at
40 to 80 s. Each member's own drift over its last two windows is reported (`drift`) and a
member whose drift exceeds the steady test's 2 % is flagged unsteady.

**Checkpoints.** With a `workdir`, each bucket's carry and time series go to
`workdir/bucket_<b>.h5` every `checkpoint_every` wall seconds and at its end; a rerun with the
same inputs skips finished buckets and resumes an unfinished one from its checkpoint.

**Failures.** A member that becomes unstable stops (its status bits say why, with the step and
time) and is excluded from the ensemble means; the other members go on.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import FLUID, distributed, io, row_count, status, tangents
from jaxsph.batch import stack
from jaxsph.datum import bulk_velocity
from jaxsph.diagnostics import depth_mean_velocity
from jaxsph.runner import ChannelSpec, initial_velocity, json_roundtrip
from jaxsph.scenes import channel, check_columns, periodic_length
from jaxsph.simulate import simulate

STEADY_TOL = 0.02  # the spec's steady test: successive window means within 2 %
# a relaxed tangent's chunks (`jaxsph.tangents.relax`) at most this fraction of its relax_time:
# 0.1 s at the default 0.25 s, as measured (benchmarks/tangent_convergence.py)
RELAX_CHUNK = 0.4

# Sound speed rule (module docstring): c_0 = max(SOUND_SPEED_FLOOR, MACH_FACTOR u_max), at the
# hydrostatic compression of COMPRESSION_SOUND_SPEED
SOUND_SPEED_FLOOR = 6.0  # [m/s] measured: benchmarks/diagnostics/sound_speed_bias.py
MACH_FACTOR = 10.0  # the reference study's rule, c_0 >= 10 u_max
COMPRESSION_SOUND_SPEED = 16.0  # [m/s] the reference study's c_0: today's compression
ASYMPTOTE_SKIP = 1.0  # [s] the start's fast (acoustic) transient, left out of the fit
# Relaxation times the fit tries [s]. Measured from the column start on the twelve tests' 30 s
# runs (benchmarks/results/calibration_cost/): 2.4 to 13 s. A longer one cannot be told from a
# drift within a run of a few seconds, and is not tried (a fit that ends at the bound says so by
# an error as large as its correction).
TAU_MAX = 30.0
_TAUS = np.geomspace(0.5, TAU_MAX, 4001)

# The neighbour search's sizes a bucket starts with (Config: particles one grid column may give a
# particle; neighbours a particle may list). Config's defaults (20, 24) fit the lattice the
# members start from, but not the arrangement their flow takes within the first second: every
# bucket of the twelve tests at 4 mm grew to 28-29 and 29 (then compiling its chunk again). A
# bucket starts with these, or with what an earlier bucket of its ensemble grew to; growth
# still guards against more.
START_SIZES = {"cell_capacity": 30, "max_neighbors": 30}


def normal_gravity_of(c0: float, settings) -> float:
    """The bed-normal gravity factor of runs at c_0 (`EnsembleSettings.compression_sound_speed`)."""
    c = settings.compression_sound_speed
    return 1.0 if c is None else min(1.0, (float(c0) / float(c)) ** 2)


def sound_speed_of(u_max: float) -> float:
    """c_0 of a channel whose start's largest velocity is u_max [m/s] (the rule when
    `EnsembleSettings.sound_speed` is None)."""
    return max(SOUND_SPEED_FLOOR, MACH_FACTOR * float(u_max))


def asymptote(t, u, window: float, skip: float = ASYMPTOTE_SKIP):
    """The asymptote of a relaxing series u(t) and what it changes in its last window's mean.

    Fits u = U_inf + A exp(-(t - t_end) / tau) to the points with t >= skip: for each tau of a
    log-spaced grid (0.5 s to TAU_MAX) U_inf and A by linear least squares, tau the one with the
    least residual. Returns (correction, error, tau): correction = U_inf / m - 1 with m the
    series' mean over the last `window` s, and error the half-range of U_inf / m over every tau
    whose residual is within 4 variances of the best (a 2-sigma profile interval), or the
    change of the correction when the fit starts 1 s later, whichever is larger; where the best
    tau is TAU_MAX (a drift, not a resolved relaxation) the error is at least the correction.
    A series too short to fit (fewer than 6 points) gives (0, nan, nan).
    """
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    ok = np.isfinite(u)
    t, u = t[ok], u[ok]
    if t.size == 0:
        return 0.0, float("nan"), float("nan")
    m = float(np.mean(u[t > t[-1] - window + 1e-9]))

    def fit(t0):
        keep = t >= t0
        tt, uu = t[keep], u[keep]
        if tt.size < 6:
            return None
        # for every tau at once: u = U_inf + A e, e = exp((t_end - t) / tau), least squares
        e = np.exp((tt[-1] - tt)[None, :] / _TAUS[:, None])
        de = e - e.mean(1, keepdims=True)
        du = uu - uu.mean()
        a = (de @ du) / np.maximum(np.sum(de * de, 1), 1e-300)
        uinf = uu.mean() - a * e.mean(1)
        rss = np.sum((du[None, :] - a[:, None] * de) ** 2, 1)
        best = int(np.argmin(rss))
        near = rss <= rss[best] + 4.0 * rss[best] / max(tt.size - 3, 1)
        return uinf[best], 0.5 * float(np.ptp(uinf[near])), float(_TAUS[best])

    first = fit(skip)
    if first is None:
        return 0.0, float("nan"), float("nan")
    later = fit(skip + 1.0)
    u_inf, half, tau = first
    err = max(half, abs(later[0] - u_inf) if later is not None else 0.0)
    if tau >= TAU_MAX * (1 - 1e-9):
        err = max(err, abs(u_inf - m))
    scale = max(abs(m), 1e-30)
    return u_inf / scale - 1.0, err / scale, tau


@dataclasses.dataclass(frozen=True)
class RowObserver:
    """dt-weighted time averages per particle row over the last `window` seconds of a run (an
    `jaxsph.Observer`): u, z, du/dz and the SPS shear stress tau_xz / rho.

    Bin k holds the fluid particles with z within half a row spacing of row k + 1 of the
    channel's lattice (z = (k + 1 - offset) dz, dz = D / round(D / d_p); offset 1/2 over the
    no-slip wall, `scenes.channel`), so that each bin follows one row and its mean elevation is
    measured rather than assumed.

    Attributes:
      n_bins: rows held (static): at least the deepest member's row count.
      dp: the particle spacing d_p [m] (static).
      offset: the rows' offset in row spacings (static): 0 (dummy wall) or 0.5 (no-slip wall).
      window: average over the steps with at most this much simulated time left [s] (data, not
        static; default: the whole run).
    """

    n_bins: int
    dp: float
    offset: float = 0.0
    window: float = dataclasses.field(default=float("inf"), compare=False, hash=False)

    def init(self, state, tags, params):
        dt = state.rho.dtype
        zb = jnp.zeros(self.n_bins, dt)
        return {"window": jnp.asarray(min(self.window, 1e30), dt),
                "w": zb, "wu": zb, "wz": zb, "wdudz": zb, "wtau": zb}

    def update(self, acc, state, tags, params, rates, dt, t_left):
        w = jnp.where(t_left <= acc["window"], dt, 0.0)
        fluid = (tags.kind == FLUID) & tags.active
        dz = params.depth / row_count(params.depth, self.dp)
        z = state.pos[:, 1]
        b = jnp.floor(z / dz + 0.5 + self.offset).astype(jnp.int32) - 1
        ok = fluid & (b >= 0) & (b < self.n_bins)
        b = jnp.where(ok, b, self.n_bins)
        wt = jnp.where(ok, w, 0.0)

        def binned(v):
            return jax.ops.segment_sum(wt * v, b, num_segments=self.n_bins + 1)[:-1]

        new = dict(acc)
        new["w"] = acc["w"] + binned(jnp.ones_like(z))
        new["wu"] = acc["wu"] + binned(state.vel[:, 0])
        new["wz"] = acc["wz"] + binned(z)
        new["wdudz"] = acc["wdudz"] + binned(rates.grad_u[:, 1])
        new["wtau"] = acc["wtau"] + binned(rates.tau[:, 1])
        return new


def rows_at(z_query, acc, nodes: bool = False):
    """The row-averaged profile of an accumulator interpolated at z_query [M] (model z above the
    zero-velocity plane), u(0) = 0 (jnp).

    Empty rows (above the surface, or rows no particle visited) repeat the last full row, so
    that the nodes stay ordered and the profile is constant above the top row. Also returns the
    model's depth mean: the time-averaged mean u of the fluid particles in the rows; with
    nodes=True also the rows' (z, u), the profile's nodes.
    """
    w, wu, wz = acc["w"], acc["wu"], acc["wz"]
    full = w > 0
    safe = jnp.where(full, w, 1.0)
    last = jax.lax.cummax(jnp.where(full, jnp.arange(w.shape[0]), 0), axis=0)
    z_rows = jnp.where(full[last], (wz / safe)[last], 0.0)
    u_rows = jnp.where(full[last], (wu / safe)[last], 0.0)
    zero = jnp.zeros(1, wu.dtype)
    u = jnp.interp(z_query, jnp.concatenate([zero, z_rows]), jnp.concatenate([zero, u_rows]))
    bulk = jnp.sum(wu) / jnp.maximum(jnp.sum(w), 1e-30)
    return (u, bulk, z_rows, u_rows) if nodes else (u, bulk)


# rows_at compiled, for the host's accumulators (eagerly, each of its operations would compile)
_rows_at = jax.jit(rows_at, static_argnames="nodes")


def row_profile(acc) -> dict:
    """The rows that particles visited: z, u, du/dz [1/s], tau_xz / rho [m^2/s^2] (numpy)."""
    a = {k: np.asarray(v, np.float64) for k, v in acc.items()}
    full = a["w"] > 0
    w = a["w"][full]
    return {"z": a["wz"][full] / w, "u": a["wu"][full] / w, "dudz": a["wdudz"][full] / w,
            "tau": a["wtau"][full] / w}


@dataclasses.dataclass(frozen=True)
class EnsembleSettings:
    """How the 2D runs of a calibration stage are made (module docstring).

    Attributes:
      dp: particle spacing d_p [m].
      duration: simulated time of each run [s].
      window: the last `window` seconds are averaged [s].
      members: realisations per channel (>= 1).
      noise: the members' random initial displacement, at most noise * d_p per axis.
      columns: periodic channel length L = columns x d_p (None: L = length_over_h x H). The
        default 10 columns rests on a measurement (module docstring).
      length_over_h: L / H where columns is None.
      buckets: batches of similar size (at most; fewer when there are fewer channels).
      integrator, cfl, scheme, turbulence: the particle solver (`jaxsph.Config`).
      sound_speed: c_0 [m/s] (`jaxsph.Config`), or None: each bucket's `sound_speed_of` its
        channels (module docstring, Sound speed).
      compression_sound_speed: the runs keep the hydrostatic compression rho_0 g_n D / c^2 of
        this sound speed c [m/s] at their own c_0 by scaling the bed-normal gravity by
        min(1, (c_0 / c)^2) (`scenes.channel`'s normal_gravity); None: full gravity.
      wall, sps, drag_points: its near-bed discretisation (`jaxsph.Config`; None: the scheme's
        default), which the members' lattice-column start shares.
      dtype: "float32" or "float64".
      seed: base seed of the members' displacements.
      checkpoint_every: wall seconds between checkpoints of a bucket.
      chunk: simulated seconds between host checks (progress, checkpoint, time series).
      asymptote: correct each member's window averages to its relaxation's asymptote
        (`asymptote`, module docstring) and report the correction's uncertainty.
    """

    dp: float = 0.004
    duration: float = 8.0
    window: float = 4.0
    members: int = 3
    noise: float = 0.01
    columns: int | None = 10
    length_over_h: float = 2.0
    buckets: int = 3
    integrator: str = "leapfrog"
    cfl: float = 1.0
    sound_speed: float | None = None
    compression_sound_speed: float | None = COMPRESSION_SOUND_SPEED
    scheme: str = "consistent"
    turbulence: str = "mixing-length"
    dtype: str = "float32"
    seed: int = 0
    checkpoint_every: float = 300.0
    chunk: float = 0.5
    wall: str | None = None
    sps: str | None = None
    drag_points: int | None = None
    asymptote: bool = True

    def near_bed(self) -> dict:
        """The near-bed options as given (Config resolves the unset ones from the scheme)."""
        return {k: v for k, v in (("wall", self.wall), ("sps", self.sps),
                                  ("drag_points", self.drag_points)) if v is not None}

    def config(self):
        """A probe `jaxsph.Config` of these settings (for its resolved options)."""
        from jaxsph import Config

        return Config(dp=self.dp, capacity=1, nx_cells=3, nz_cells=1, z_min=0.0,
                      scheme=self.scheme, integrator=self.integrator, cfl=self.cfl,
                      sound_speed=self.sound_speed or SOUND_SPEED_FLOOR,
                      turbulence=self.turbulence,
                      **self.near_bed())

    def check(self):
        """Raises ValueError, saying what to change, for settings that cannot run."""
        if not self.dp > 0:
            raise ValueError(f"d_p = {self.dp} m must be positive")
        if not 0 < self.window < self.duration:
            raise ValueError(f"the averaging window ({self.window} s) must be positive and"
                             f" shorter than the run ({self.duration} s)")
        if self.members < 1:
            raise ValueError(f"members = {self.members}: need at least one realisation")
        if not 0 <= self.noise < 0.5:
            raise ValueError(f"noise = {self.noise} d_p must lie in [0, 0.5)")
        check_columns(self.columns, "columns =")
        if not self.length_over_h > 0:
            raise ValueError(f"length_over_h = {self.length_over_h}: the channel length must be a"
                             " positive multiple of the depth")
        if self.buckets < 1:
            raise ValueError(f"buckets = {self.buckets}: need at least one")
        if self.compression_sound_speed is not None and not self.compression_sound_speed > 0:
            raise ValueError(f"compression_sound_speed = {self.compression_sound_speed} m/s must"
                             " be positive (or None: full bed-normal gravity)")
        if self.sound_speed is not None and not self.sound_speed > 0:
            raise ValueError(f"sound_speed = {self.sound_speed} m/s must be positive (or None:"
                             " the rule of `sound_speed_of`)")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"unknown dtype {self.dtype!r}; expected float32 or float64")

    def length(self, depth: float) -> float:
        """The periodic length L of a channel of depth H [m]."""
        return periodic_length(depth, self.dp, columns=self.columns,
                               length_over_h=self.length_over_h)

    @property
    def jnp_dtype(self):
        return jnp.float32 if self.dtype == "float32" else jnp.float64


DEFAULT_SETTINGS = EnsembleSettings()


def best_cuts(sizes, count: int) -> list[list[int]]:
    """Indices of `sizes` in at most `count` groups of consecutive sizes (sorted), the cuts
    minimising the padded total sum over groups of (largest size x members)."""
    order = [int(i) for i in np.argsort(np.asarray(sizes), kind="stable")]
    s = [float(sizes[i]) for i in order]
    n, count = len(s), max(1, min(count, len(s)))
    # cost[k][j]: the least padded total of the first j sizes in k groups
    inf = float("inf")
    cost = [[inf] * (n + 1) for _ in range(count + 1)]
    cut = [[0] * (n + 1) for _ in range(count + 1)]
    cost[0][0] = 0.0
    for k in range(1, count + 1):
        for j in range(1, n + 1):
            for i in range(k - 1, j):
                c = cost[k - 1][i] + s[j - 1] * (j - i)
                if c < cost[k][j]:
                    cost[k][j], cut[k][j] = c, i
    k = min(range(1, count + 1), key=lambda k: (cost[k][n], k))
    groups, j = [], n
    while k > 0:
        i = cut[k][j]
        groups.append(order[i:j])
        j, k = i, k - 1
    return groups[::-1]


def padding_waste(sizes, groups) -> float:
    """Empty slots over all slots when each group is padded to its largest member."""
    slots = sum(max(sizes[i] for i in g) * len(g) for g in groups)
    return 1.0 - sum(sizes) / slots


@dataclasses.dataclass
class EnsembleResult:
    """The runs of one stage (arrays over [channels, members]; numpy).

    Attributes:
      specs: the channels (ChannelSpec, with their R_d).
      settings: the EnsembleSettings.
      bulk: each member's time-averaged bulk velocity over the window: its mean velocity over
        the stated depth above the datum (`member_bulk`; in the bed reading the mean of all its
        fluid particles) [m/s].
      drift: relative change of U between the last two windows of each member.
      flags: status bits of each member (0 = ok).
      fail_time: time at which a member became unstable [s] (nan if it did not).
      accum: per channel, the members' row accumulators (dict of [members, rows] arrays).
      series: per channel: "t" [chunks] and "u" [chunks, members], the mean velocity in time.
      wall, cpu: seconds of the stage (all buckets; the CPU time of this process).
      padding: the buckets' padding waste.
      particles: particles of each channel.
      sound_speed: c_0 each channel ran with [m/s].
      steps: [channels, members] time steps each member took.
      asymptote, asymptote_err: [channels, members] the relative correction of each member's
        window averages to its fitted asymptote (`asymptote`; applied to `bulk` and to the
        profiles; 0 when EnsembleSettings.asymptote is off) and its uncertainty (nan: not
        estimated).
      dbulk: with `run_ensemble(..., tangent=True)`, [channels, members] the forward-mode
        derivative dU/dR_d of each member's window-averaged bulk velocity (`member_bulk`) [1/s],
        through the whole run (`jaxsph.tangents`); the asymptote's correction factor is applied
        to it as to `bulk`. None without tangents.
      dseries: per channel, [chunks, members] d(mean velocity)/dR_d in time (the tangent's
        history, on `series`' times).
      daccum: per channel, the members' accumulator tangents (dict of [members, rows]).
    """

    specs: list
    settings: EnsembleSettings
    bulk: np.ndarray
    drift: np.ndarray
    flags: np.ndarray
    fail_time: np.ndarray
    accum: list
    series: list
    wall: float
    cpu: float
    padding: float
    particles: list
    sound_speed: np.ndarray | None = None
    steps: np.ndarray | None = None
    asymptote: np.ndarray | None = None
    asymptote_err: np.ndarray | None = None
    dbulk: np.ndarray | None = None
    dseries: list | None = None
    daccum: list | None = None

    def _factor(self, i: int) -> np.ndarray:
        """[members] the asymptote's factor on channel i's members' velocities."""
        a = self.asymptote
        return np.ones(self.bulk.shape[1]) if a is None else 1.0 + np.nan_to_num(a[i])

    @property
    def ok(self) -> np.ndarray:
        """[channels, members]: stable and steady (drift within the steady test's 2 %; a run
        too short for two windows has no drift and is not held to the test)."""
        return ((self.flags & status.UNSTABLE) == 0) & np.isfinite(self.bulk) & ~(
            np.abs(self.drift) >= STEADY_TOL)

    def status_of(self, i: int, k: int) -> str:
        if (self.flags[i, k] & status.UNSTABLE) != 0:
            return (f"unstable at t = {self.fail_time[i, k]:.3f} s:"
                    f" {status.describe(int(self.flags[i, k]))}")
        if abs(self.drift[i, k]) >= STEADY_TOL:
            return f"not steady: U changed by {100 * self.drift[i, k]:+.2f} % between windows"
        if not np.isfinite(self.drift[i, k]):
            return "ok (run shorter than two windows: no steady test)"
        return "ok"

    def member_u_at(self, i: int, z) -> np.ndarray:
        """[members, M] each member's time-averaged velocity at elevations z above the datum of
        channel i's spec [m/s]."""
        acc = self.accum[i]
        spec = self.specs[i]
        z = jnp.asarray(spec.reference.model_z(np.asarray(z, float), spec.rd), jnp.float64)
        f = self._factor(i)
        return np.stack([f[m] * np.asarray(_rows_at(z, {k: jnp.asarray(v[m], jnp.float64)
                                                        for k, v in acc.items()})[0])
                         for m in range(self.bulk.shape[1])])

    def member_du_at(self, i: int, z) -> np.ndarray:
        """[members, M] d(member_u_at)/dR_d at elevations z above the datum [1/s]: the rows'
        tangent (a run with tangents), and in the crest datum the points' own move, since z
        above the datum sits at z + R_d above the zero-velocity plane."""
        if self.daccum is None:
            raise ValueError("this stage ran without tangents; run_ensemble(..., tangent=True)")
        spec = self.specs[i]
        f = self._factor(i)
        keys = ("w", "wu", "wz")
        out = []
        with jax.enable_x64(True):
            zq = jnp.asarray(np.asarray(z, float))
            for m in range(self.bulk.shape[1]):
                acc = {k: jnp.asarray(self.accum[i][k][m], jnp.float64) for k in keys}
                dacc = {k: jnp.asarray(self.daccum[i][k][m], jnp.float64) for k in keys}

                def u_of(a, r):
                    return rows_at(spec.reference.model_z(zq, r), a)[0]

                _, du = jax.jvp(u_of, (acc, jnp.asarray(spec.rd, jnp.float64)),
                                (dacc, jnp.asarray(1.0, jnp.float64)))
                out.append(f[m] * np.asarray(du))
        return np.stack(out)

    def u_at(self, i: int, z) -> np.ndarray:
        """The mean over the channel's good members of the velocity at z above the datum [m/s]
        (nan if none)."""
        good = self.ok[i]
        if not good.any():
            return np.full(np.shape(z), np.nan)
        return self.member_u_at(i, z)[good].mean(0)

    def profile(self, i: int) -> dict:
        """The good members' mean row profile of channel i (row_profile of the summed rows), z
        above the zero-velocity plane, and z_datum above the spec's datum."""
        good = self.ok[i] if self.ok[i].any() else np.ones(self.bulk.shape[1], bool)
        acc = {k: np.asarray(v)[good].sum(0) for k, v in self.accum[i].items() if k != "window"}
        prof = row_profile(acc)
        f = float(np.mean(self._factor(i)[good]))
        prof["u"], prof["dudz"] = f * prof["u"], f * prof["dudz"]
        spec = self.specs[i]
        prof["z_datum"] = prof["z"] - float(spec.reference.shift(spec.rd))
        return prof

    def summary(self, i: int) -> dict:
        good = self.ok[i]
        u = self.bulk[i][good]
        err = (np.full(good.shape, np.nan) if self.asymptote_err is None
               else self.asymptote_err[i])
        return {"U": float(u.mean()) if u.size else float("nan"),
                "U_spread": float(u.std(ddof=1)) if u.size > 1 else 0.0,
                "asymptote": float(np.mean(self.asymptote[i][good]))
                if self.asymptote is not None and good.any() else 0.0,
                "asymptote_err": float(np.max(err[good])) if good.any() else float("nan"),
                "sound_speed": (float(self.sound_speed[i]) if self.sound_speed is not None
                                else float("nan")),
                "members_ok": int(good.sum()), "members": int(self.bulk.shape[1]),
                "max_drift": float(np.max(np.abs(self.drift[i]))),
                "status": [self.status_of(i, k) for k in range(self.bulk.shape[1])]}


def _member_scene(spec: ChannelSpec, k: int, settings: EnsembleSettings, lmax, hmax, velocity,
                  sphere_diameter, sound_speed, dtype=None):
    s = settings
    return channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=s.dp,
                   length=s.length(spec.depth), sphere_diameter=sphere_diameter,
                   velocity=velocity, length_max=lmax, depth_max=hmax, jitter=s.noise,
                   datum=spec.reference,
                   seed=s.seed + 7919 * k + 1, scheme=s.scheme, dtype=dtype or s.jnp_dtype,
                   turbulence=s.turbulence, integrator=s.integrator, cfl=s.cfl,
                   sound_speed=sound_speed, normal_gravity=normal_gravity_of(sound_speed, s),
                   **s.near_bed())


def channel_particles(spec: ChannelSpec, settings: EnsembleSettings) -> int:
    """Particles of one member (fluid and bed), for the bucketing."""
    from jaxsph.scenes import BED_ROWS

    nx = int(round(settings.length(spec.depth) / settings.dp))
    return nx * (row_count(spec.model_depth, settings.dp) + BED_ROWS)


def _inputs(specs, settings, sphere_diameter, group) -> dict:
    return json_roundtrip({"specs": [specs[i].inputs() for i in group],
                           "settings": dataclasses.asdict(settings),
                           "sphere_diameter": sphere_diameter})


def run_ensemble(specs, settings: EnsembleSettings = DEFAULT_SETTINGS, *,
                 sphere_diameter: float = 0.024, workdir: str | None = None,
                 log=print, label: str = "stage", tangent: bool = False,
                 tangent_options: dict | None = None) -> EnsembleResult:
    """Runs every channel of `specs` (ChannelSpec, each with its R_d) as `settings.members`
    realisations, bucketed by size, and returns their averages (module docstring).

    Args:
      specs: the channels.
      settings: how (EnsembleSettings).
      sphere_diameter: d_s [m] of every channel.
      workdir: folder for the buckets' checkpoints (None: none kept).
      log: called with one progress line per host check interval (None: silent).
      label: names the stage in the progress lines.
      tangent: also carry each member's forward-mode derivative with respect to R_d through the
        whole run (`jaxsph.tangents`; the scene's own derivative included: the crest datum's
        depth, the column start); the result's `dbulk`, `dseries` and `daccum` hold it.
      tangent_options: `simulate`'s time_step and positions for the tangent, and "start":
        "scene" (default: the tangent starts as the scene's derivative, the column start's
        dU/dR_d included) or "geometry" (its velocities' tangent starts at zero: a test of
        whether the tangent relaxes to its own steady value).
    """
    settings.check()
    s = settings
    members = s.members
    sizes = [channel_particles(sp, s) for sp in specs]
    groups = best_cuts(sizes, s.buckets)
    waste = padding_waste(sizes, groups)
    n_rows = max(row_count(sp.model_depth, s.dp) for sp in specs) + 1
    observer = RowObserver(n_bins=n_rows, dp=s.dp, offset=0.5 if s.config().noslip else 0.0,
                           window=s.window)
    nspec = len(specs)
    bulk = np.full((nspec, members), np.nan)
    drift = np.full((nspec, members), np.nan)
    flags = np.zeros((nspec, members), np.int64)
    fail_time = np.full((nspec, members), np.nan)
    accum, series = [None] * nspec, [None] * nspec
    c0 = np.full(nspec, np.nan)
    steps = np.zeros((nspec, members), np.int64)
    corr = np.zeros((nspec, members))
    corr_err = np.full((nspec, members), np.nan)
    dbulk = np.full((nspec, members), np.nan) if tangent else None
    dseries = [None] * nspec if tangent else None
    daccum = [None] * nspec if tangent else None
    cpu0, wall0 = time.process_time(), time.perf_counter()
    if workdir is not None:
        os.makedirs(workdir, exist_ok=True)
    say = log or (lambda *a: None)
    say(f"{label}: {nspec} channels x {members} members in {len(groups)} buckets"
        f" ({', '.join(str(len(g) * members) for g in groups)} members; padding waste"
        f" {100 * waste:.1f} %), {s.duration:g} s each at d_p = {s.dp:g} m")
    grown = dict(START_SIZES)  # what the buckets' lists have needed so far
    for b, group in enumerate(groups):
        out = _run_bucket(b, group, specs, s, observer, sphere_diameter, workdir, say, label,
                          len(groups), tangent, tangent_options or {}, grown)
        grown = {k: max(v, out["sizes"][k]) for k, v in grown.items()}
        for j, i in enumerate(group):
            sl = slice(j * members, (j + 1) * members)
            acc = {k: np.asarray(v)[sl] for k, v in out["accum"].items()}
            accum[i] = acc
            bulk[i] = [member_bulk(specs[i], {k: v[m] for k, v in acc.items()})
                       for m in range(members)]
            flags[i] = out["flags"][sl]
            fail_time[i] = out["fail_time"][sl]
            t, u = out["t"], out["u"][:, sl]
            series[i] = {"t": t, "u": u}
            drift[i] = _drift(t, u, s.window)
            c0[i] = out["sound_speed"]
            steps[i] = out["steps"][sl]
            if s.asymptote:
                for m in range(members):
                    corr[i, m], corr_err[i, m], _ = asymptote(t, u[:, m], s.window)
            bulk[i] = bulk[i] * (1.0 + corr[i])
            bulk[i] = np.where((flags[i] & status.UNSTABLE) != 0, np.nan, bulk[i])
            if tangent:
                dacc = {k: np.asarray(v)[sl, 0] for k, v in out["daccum"].items()}
                daccum[i] = dacc
                dseries[i] = out["du"][:, sl]
                dbulk[i] = [member_bulk_tangent(specs[i], {k: v[m] for k, v in acc.items()},
                                                {k: v[m] for k, v in dacc.items()})
                            for m in range(members)]
                dbulk[i] = np.where(np.isfinite(bulk[i]), dbulk[i] * (1.0 + corr[i]), np.nan)
    return EnsembleResult(specs=list(specs), settings=s, bulk=bulk, drift=drift, flags=flags,
                          fail_time=fail_time, accum=accum, series=series,
                          wall=time.perf_counter() - wall0, cpu=time.process_time() - cpu0,
                          padding=waste, particles=sizes, sound_speed=c0, steps=steps,
                          asymptote=corr, asymptote_err=corr_err, dbulk=dbulk, dseries=dseries,
                          daccum=daccum)


def _drift(t, u, window) -> np.ndarray:
    """Relative change of each member's mean U between the last two windows ([members])."""
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    if t.size == 0:
        return np.full(u.shape[1:], np.nan)
    last = t > t[-1] - window + 1e-9
    prev = (t > t[-1] - 2 * window + 1e-9) & ~last
    if not prev.any() or not last.any():
        return np.full(u.shape[1:], np.nan)
    a, b = u[prev].mean(0), u[last].mean(0)
    return (b - a) / np.maximum(np.abs(b), 1e-30)


def bucket_sound_speed(group, specs, s: EnsembleSettings, sphere_diameter: float = 0.024
                       ) -> float:
    """c_0 of one bucket: the settings' own, or the largest `sound_speed_of` the channels'
    column starts (one compiled batch has one c_0)."""
    if s.sound_speed is not None:
        return float(s.sound_speed)
    u_max = 0.0
    for i in group:
        z = np.linspace(0.0, specs[i].model_depth, 201)
        u_max = max(u_max, float(np.max(np.abs(_column_start(specs[i], s, sphere_diameter)(z)))))
    return sound_speed_of(u_max)


def bucket_directions(group, specs, s: EnsembleSettings, sound_speed: float,
                      sphere_diameter: float = 0.024):
    """d(scene)/dR_d of every member of the channels specs[group] (`jaxsph.tangents`), stacked
    like `bucket_batch`'s scenes: the builder's central differences at R_d (1 +- step), each
    with its own column start (solved before, in the run's dtype)."""
    from jaxsph import tangents

    lmax = max(s.length(specs[i].depth) for i in group)
    hmax = max(specs[i].model_depth for i in group)
    dirs = []
    for i in group:
        sp = specs[i]
        h = tangents.DIRECTION_STEP * max(abs(float(sp.rd)), 1e-12)
        starts = {r: _column_start(dataclasses.replace(sp, rd=r), s, sphere_diameter)
                  for r in (float(sp.rd) + h, float(sp.rd) - h, float(sp.rd))}
        for k in range(s.members):
            def build(rd, dtype, k=k, sp=sp, starts=starts):
                return _member_scene(dataclasses.replace(sp, rd=rd), k, s, lmax, hmax,
                                     starts[rd], sphere_diameter, sound_speed, dtype=dtype)

            dirs.append(tangents.directions(build, {"rd": float(sp.rd)}, dtype=s.jnp_dtype))
    return tangents.stack_directions(dirs)


def bucket_batch(group, specs, s: EnsembleSettings, sphere_diameter: float = 0.024):
    """The batch of every member of the channels specs[group] (one bucket)."""
    lmax = max(s.length(specs[i].depth) for i in group)
    hmax = max(specs[i].model_depth for i in group)
    c0 = bucket_sound_speed(group, specs, s, sphere_diameter)
    scenes = []
    for i in group:
        vel = _column_start(specs[i], s, sphere_diameter)
        scenes += [_member_scene(specs[i], k, s, lmax, hmax, vel, sphere_diameter, c0)
                   for k in range(s.members)]
    return stack(scenes)


@functools.lru_cache(maxsize=64)
def _column_start_cached(spec: ChannelSpec, dp, sphere_diameter, turbulence, scheme, near_bed):
    return initial_velocity(spec, "column", dp=dp, sphere_diameter=sphere_diameter,
                            turbulence=turbulence, scheme=scheme, near_bed=dict(near_bed))


def _column_start(spec, s, sphere_diameter):
    """The members' start: the lattice column of the runs' own scheme and near-bed options (the
    2D scheme's exact 1D reduction) at the channel's R_d."""
    key = ChannelSpec(depth=float(spec.depth), slope=float(spec.slope), rd=float(spec.rd),
                      datum=spec.datum, datum_offset=float(spec.datum_offset))
    return _column_start_cached(key, s.dp, float(sphere_diameter), s.turbulence, s.scheme,
                                tuple(sorted(s.near_bed().items())))


def _bulk_traced(spec: ChannelSpec, acc, rd, full):
    """`member_bulk` in jax.numpy, on the rows `full` (host bool), for its tangent."""
    w, wu, wz = acc["w"], acc["wu"], acc["wz"]
    mean_u = jnp.sum(wu) / jnp.sum(w)
    return bulk_velocity(mean_u, z=wz[full] / w[full], u=wu[full] / w[full], depth=spec.depth,
                         rd=rd, datum=spec.reference)


def member_bulk_tangent(spec: ChannelSpec, acc, dacc) -> float:
    """d(member_bulk)/dR_d of one member from its accumulator and the accumulator's tangent:
    the rows' mean, and, in the crest datum, the layer below the crests, whose top moves with
    R_d."""
    full = np.asarray(acc["w"]) > 0
    keys = ("w", "wu", "wz")
    with jax.enable_x64(True):
        prim = {k: jnp.asarray(acc[k], jnp.float64) for k in keys}
        tan = {k: jnp.asarray(dacc[k], jnp.float64) for k in keys}
        _, d = jax.jvp(lambda a, r: _bulk_traced(spec, a, r, full),
                       (prim, jnp.asarray(spec.rd, jnp.float64)),
                       (tan, jnp.asarray(1.0, jnp.float64)))
    return float(d)


def member_bulk(spec: ChannelSpec, acc) -> float:
    """One member's bulk velocity over the stated depth above the datum (`jaxsph.datum`) from
    its row accumulator: the rows' mean u, less the flow below the datum."""
    mean_u = float(np.sum(acc["wu"]) / max(float(np.sum(acc["w"])), 1e-30))
    prof = row_profile(acc)
    return float(bulk_velocity(mean_u, z=prof["z"], u=prof["u"], depth=spec.depth, rd=spec.rd,
                               datum=spec.reference))


def _run_bucket(b, group, specs, s, observer, sphere_diameter, workdir, say, label, n_buckets,
                tangent=False, tangent_options=None, sizes=None):
    """One bucket's batch from its start or its checkpoint, to the end of the run; `sizes`: the
    neighbour search's sizes to start with (Config fields, at least; `START_SIZES`)."""
    inputs = _inputs(specs, s, sphere_diameter, group)
    if tangent:  # (only when on: checkpoints of plain runs keep their inputs)
        inputs["tangent"] = {"names": ["rd"], **(tangent_options or {})}
    path = None if workdir is None else os.path.join(workdir, f"bucket_{b}.h5")
    batch = bucket_batch(group, specs, s, sphere_diameter)
    if sizes:
        batch = dataclasses.replace(batch, cfg=batch.cfg.replace(
            **{k: max(v, getattr(batch.cfg, k)) for k, v in sizes.items()}))
    size = batch.size
    c0 = batch.cfg.sound_speed
    options = dict(tangent_options or {})
    start = options.pop("start", "scene")
    if start not in ("scene", "geometry"):
        raise ValueError(f"unknown tangent start {start!r}; expected scene or geometry")
    dirs = bucket_directions(group, specs, s, c0, sphere_diameter) if tangent else None
    if dirs is not None and start == "geometry":
        dirs = dirs._replace(state=dirs.state._replace(vel=jnp.zeros_like(dirs.state.vel)))
    tan0 = None
    say(f"{label}: bucket {b + 1}/{n_buckets}: c_0 = {c0:.3g} m/s"
        + (f" (max({SOUND_SPEED_FLOOR:g} m/s, {MACH_FACTOR:g} u_max) of its channels)"
           if s.sound_speed is None else "")
        + f", bed-normal gravity x {normal_gravity_of(c0, s):.3g}")
    carry, t0, steps0 = None, 0.0, 0
    log = {"t": [], "u": []}
    if tangent:
        log["du"] = []
    if path is not None and os.path.exists(path):
        ck = io.read_checkpoint(path)
        if ck["inputs"] != inputs:
            raise ValueError(f"{path!r} holds runs with other inputs (channels, R_d or settings);"
                             " remove it, or resume with the same options")
        t_done = np.asarray(ck["time"], float)
        log = {"t": list(np.asarray(ck["series"].get("t", []))),
               "u": list(np.asarray(ck["series"].get("u", np.zeros((0, size)))))}
        if tangent:
            log["du"] = list(np.asarray(ck["series"].get("du", np.zeros((0, size)))))
            tan0 = io.tangent_from_dict(ck["tangent"], s.jnp_dtype)
        carry = io.carry_from_dict(ck["carry"], s.jnp_dtype)
        kept = {k: v for k, v in ck["config"].items()
                if k in ("cell_capacity", "max_neighbors", "rebuild_every", "skin", "capacity",
                         "ghost_capacity")}
        batch = dataclasses.replace(batch, cfg=batch.cfg.replace(**kept))
        if np.all(t_done >= s.duration - 1e-9):
            say(f"{label}: bucket {b + 1}/{n_buckets} already finished in {path}")
            return _bucket_out(carry, ck["flags"], np.full(size, np.nan), log, ck["steps"],
                               batch.cfg, tan0)
        t0, steps0 = t_done, np.asarray(ck["steps"])
        say(f"{label}: bucket {b + 1}/{n_buckets} resumed at t = {float(np.min(t0)):.2f} s")
    last_ck, wall0 = [time.perf_counter()], time.perf_counter()
    last_say = [-np.inf]

    def on_chunk(info):
        c = info["carry"]
        u = np.asarray(depth_mean_velocity(c.state, c.tags))
        t = np.asarray(info["time"], float)
        log["t"].append(float(t.min()))
        log["u"].append(u)
        if tangent:
            log["du"].append(_mean_velocity_tangent(info["tangent"], c.tags))
        now = time.perf_counter()
        if now - last_say[0] > 60.0 or t.min() >= s.duration - 1e-9:
            last_say[0] = now
            bad = int(np.sum((np.asarray(info["flags"]) & status.UNSTABLE) != 0))
            say(f"{label}: bucket {b + 1}/{n_buckets} ({size} members) t = {t.min():6.2f} /"
                f" {s.duration:g} s, wall {now - wall0:6.0f} s, U = {u.min():.4f} .."
                f" {u.max():.4f} m/s" + (f", {bad} unstable" if bad else ""))
        if path is not None and now - last_ck[0] > s.checkpoint_every:
            _save(path, c, info["time"], info["steps"] + steps0, info["flags"], info["cfg"],
                  inputs, log, info["tangent"])
            last_ck[0] = now

    dt_est = s.cfl * 1.2 * s.dp / (batch.cfg.sound_speed + 1.0)
    chunk = min(s.chunk, s.window / 5)  # at least five points of U(t) in each window
    if tangent and options.get("positions") == "relaxed":  # (relaxed between chunks)
        chunk = min(chunk, RELAX_CHUNK * options.get("relax_time", tangents.RELAX_TIME))
    blocks = max(1, int(round(chunk / dt_est / batch.cfg.shepard_every)))
    res = simulate(batch, duration=s.duration, observer=observer, callback=on_chunk,
                   carry=carry, time_offset=t0, t_end=s.duration, blocks_per_chunk=blocks,
                   tangent=dirs, tangent_carry=tan0, **options)
    from jaxsph.runner import _final_carry

    final = _final_carry(res)
    if path is not None:
        _save(path, final, res.time, res.steps + steps0, res.flags, res.cfg, inputs, log,
              res.tangent)
        distributed.barrier("bucket checkpoint written")  # (before any process reads it back)
    return _bucket_out(final, res.flags, res.fail_time, log, res.steps + steps0, res.cfg,
                       res.tangent)


def _mean_velocity_tangent(tan, tags) -> np.ndarray:
    """[members] d(mean fluid velocity)/dR_d of a batch's tangent (its first direction): the
    mean is linear, so it is `depth_mean_velocity` of the tangent's velocities."""
    return np.asarray(depth_mean_velocity(tan.state._replace(vel=tan.state.vel[:, 0]), tags))


def _save(path, carry, t, steps, flags, cfg, inputs, log, tangent=None):
    """A bucket's checkpoint: its carry, times, steps, status, configuration and U(t) (and the
    tangent, with its history, in a tangent run). Written once: by process 0 of a
    multi-process run (`jaxsph.distributed`; every process holds the whole batch)."""
    if not distributed.is_main():
        return
    io.write_checkpoint(path, carry=carry, time=t, steps=steps, flags=flags, cfg=cfg,
                        inputs=inputs, tangent=tangent,
                        series={k: np.asarray(v) for k, v in log.items()})


def _bucket_out(carry, flags, fail_time, log, steps, cfg, tangent=None):
    acc = carry.accum
    out = {"steps": np.asarray(steps, np.int64), "sound_speed": float(cfg.sound_speed),
           "sizes": {k: int(getattr(cfg, k)) for k in START_SIZES},
           "accum": {k: np.asarray(v) for k, v in acc.items()},
           "flags": np.asarray(flags, np.int64), "fail_time": np.asarray(fail_time, float),
           "t": np.asarray(log["t"], float), "u": np.asarray(log["u"], float)}
    if tangent is not None:
        out["daccum"] = {k: np.asarray(v) for k, v in tangent.accum.items()}
        out["du"] = np.asarray(log["du"], float)
    return out
