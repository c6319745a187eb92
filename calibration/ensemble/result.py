"""The runs of one stage (`EnsembleResult`): per channel and member, U, its drift, status,
profile and tangent.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from calibration.ensemble.asymptote import STEADY_TOL
from calibration.ensemble.observe import _rows_at, row_profile, rows_at
from calibration.ensemble.settings import EnsembleSettings
from jaxsph import status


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
