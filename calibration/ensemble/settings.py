"""How the 2D runs of a calibration stage are made: `EnsembleSettings`, and the sound speed rule.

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
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaxsph.scenes import check_columns, periodic_length

# Sound speed rule (module docstring): c_0 = max(SOUND_SPEED_FLOOR, MACH_FACTOR u_max), at the
# hydrostatic compression of COMPRESSION_SOUND_SPEED
SOUND_SPEED_FLOOR = 6.0  # [m/s] measured: benchmarks/diagnostics/sound_speed_bias.py
MACH_FACTOR = 10.0  # the reference study's rule, c_0 >= 10 u_max
COMPRESSION_SOUND_SPEED = 16.0  # [m/s] the reference study's c_0: today's compression

def normal_gravity_of(c0: float, settings) -> float:
    """The bed-normal gravity factor of runs at c_0 (`EnsembleSettings.compression_sound_speed`)."""
    c = settings.compression_sound_speed
    return 1.0 if c is None else min(1.0, (float(c0) / float(c)) ** 2)


def sound_speed_of(u_max: float) -> float:
    """c_0 of a channel whose start's largest velocity is u_max [m/s] (the rule when
    `EnsembleSettings.sound_speed` is None)."""
    return max(SOUND_SPEED_FLOOR, MACH_FACTOR * float(u_max))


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
