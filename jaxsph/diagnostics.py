"""Diagnostics: time- and space-averaged profiles accumulated inside the compiled loop, the
steady-state and uniformity tests, and the analytical references (spec section 7).

    obs = ProfileObserver(n_bins=20, window=2.0)     # average over the last 2 s of the run
    res = simulate(scene, duration=10.0, observer=obs)
    prof = profiles(res.accum, scene.params)         # z, u, du/dz, tau_xz / rho, drag, ...

The observer's static fields (bin count, extent) are part of the compiled program; its window is
carried in the accumulator as data, so changing it does not recompile.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.physics.turbulence import KAPPA
from jaxsph.state import FLUID, GRAVITY, row_count

STATIONS = (0.25, 0.5, 0.75)  # x / L of the uniformity check
B_ROUGH = 8.5  # B_r of the rough-wall log law (Eq. 21)


@dataclasses.dataclass(frozen=True)
class ProfileObserver:
    """Accumulates dt-weighted sums over the averaging window, binned in z.

    Two binnings. Without `dp`, `n_bins` bins share the extent 0 <= z < z_extent * D of each
    channel (D = params.depth, the model's depth), so a bin's width scales with D. With `dp`,
    each channel's bins follow its own particle rows (`RowObserver`'s rule): width
    dz = D / row_count(D, d_p), bin k centred on row k + 1 at z = (k + 1 - offset) dz, and
    `n_bins` is only how many are held (enough for the deepest channel; a shallower one's top
    bins stay empty). Row bins make a channel's profile independent of the other channels of
    its batch, which bins sized for the batch do not (`jaxsph.runner.run_channels` uses them).

    Attributes:
      n_bins: bins held (static).
      z_extent: extent of the bins in units of the depth D, without `dp` (static).
      window: the averaging window is the last `window` seconds of the run (data, not static).
      dp: the particle spacing d_p [m] of row bins, or None (static).
      offset: the rows' offset in row spacings (static): 0 (dummy wall) or 0.5 (no-slip wall).
    """

    n_bins: int = 20
    z_extent: float = 1.05
    window: float = dataclasses.field(default=float("inf"), compare=False, hash=False)
    dp: float | None = None
    offset: float = 0.0

    def width(self, depth):
        """The bins' width for a channel of model depth D [m] (host floats or arrays)."""
        if self.dp is None:
            return self.z_extent * depth / self.n_bins
        return depth / row_count(depth, self.dp)

    @property
    def centre(self) -> float:
        """Bin k's centre is (k + centre) widths above z = 0."""
        return 0.5 if self.dp is None else 1.0 - self.offset

    def init(self, state, tags, params):
        dt = state.rho.dtype
        zb = jnp.zeros(self.n_bins, dt)
        zs = jnp.zeros(len(STATIONS), dt)
        return {
            "window": jnp.asarray(min(self.window, 1e30), dt),
            "weight": jnp.zeros((), dt),
            "count": zb, "u": zb, "dudz": zb, "tau_xz": zb, "drag": zb, "nu_t": zb,
            "w": zb, "uw": zb,
            "station_u": zs, "station_n": zs,
        }

    def update(self, acc, state, tags, params, rates, dt, t_left):
        w = jnp.where(t_left <= acc["window"], dt, 0.0)
        fluid = (tags.kind == FLUID) & tags.active
        z = state.pos[:, 1]
        b = jnp.floor(z / self.width(params.depth) + 0.5 - self.centre).astype(jnp.int32)
        ok = fluid & (b >= 0) & (b < self.n_bins)
        b = jnp.where(ok, b, self.n_bins)
        wt = jnp.where(ok, w, 0.0)

        def binned(values):
            return jax.ops.segment_sum(wt * values, b, num_segments=self.n_bins + 1)[:-1]

        u = state.vel[:, 0]
        new = dict(acc)
        new["weight"] = acc["weight"] + w
        new["count"] = acc["count"] + binned(jnp.ones_like(u))
        new["u"] = acc["u"] + binned(u)
        vz = state.vel[:, 1]
        new["w"] = acc["w"] + binned(vz)
        new["uw"] = acc["uw"] + binned(u * vz)
        new["dudz"] = acc["dudz"] + binned(rates.grad_u[:, 1])
        new["tau_xz"] = acc["tau_xz"] + binned(rates.tau[:, 1])
        new["drag"] = acc["drag"] + binned(rates.drag[:, 0])
        new["nu_t"] = acc["nu_t"] + binned(rates.nu_t)
        xrel = jnp.mod(state.pos[:, 0] / params.length, 1.0)
        centres = jnp.asarray(STATIONS, u.dtype)
        near = (jnp.abs(xrel[None, :] - centres[:, None]) < 0.125) & fluid[None, :]
        new["station_u"] = acc["station_u"] + w * jnp.sum(jnp.where(near, u, 0.0), 1)
        new["station_n"] = acc["station_n"] + w * jnp.sum(near, 1)
        return new


def profiles(accum, params, observer: ProfileObserver | None = None) -> dict:
    """Averaged profiles from an accumulator (numpy; works for a batch with a leading axis).

    Returns a dict with z (bin centres) [m] and the bin means of u [m/s], du/dz [1/s],
    tau_xz / rho [m^2/s^2] (SPS shear stress), drag [m/s^2] and nu_t [m^2/s]; `reynolds_xz`,
    the resolved (particle) Reynolds stress -<u'w'> = -(<uw> - <u><w>) [m^2/s^2], the momentum
    that the particles' own velocity fluctuations carry across a level; `station_u`, the
    time-averaged mean velocity at x = 0.25 L, 0.5 L, 0.75 L; and `weight`, the averaged time [s].
    """
    obs = observer or ProfileObserver(n_bins=int(np.shape(accum["count"])[-1]))
    acc = {k: np.asarray(v, np.float64) for k, v in accum.items()}
    depth = np.asarray(params.depth, np.float64)
    width = np.reshape([obs.width(float(d)) for d in depth.ravel()], depth.shape)
    centres = (np.arange(obs.n_bins) + obs.centre) * width[..., None]
    count = acc["count"]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = {k: np.where(count > 0, acc[k] / count, np.nan)
               for k in ("u", "dudz", "tau_xz", "drag", "nu_t", "w", "uw")}
        out["reynolds_xz"] = -(out.pop("uw") - out["u"] * out.pop("w"))
        out["station_u"] = acc["station_u"] / acc["station_n"]
    out["z"] = centres
    out["count"] = count / np.maximum(acc["weight"], 1e-300)[..., None]
    out["weight"] = acc["weight"]
    return out


def depth_mean_velocity(state, tags):
    """Mean streamwise velocity of the active fluid particles (the depth mean of a uniform flow,
    since the particles fill the depth evenly) [m/s]. Works on a batch too."""
    fluid = (tags.kind == FLUID) & tags.active
    u = state.vel[..., 0]
    return jnp.sum(jnp.where(fluid, u, 0.0), -1) / jnp.sum(fluid, -1)


@jax.jit
def velocity_above(state, tags, shift, dz):
    """The instantaneous mean streamwise velocity of the water above the plane z = shift [m/s].

    Each active fluid particle stands for its row's slab [z - dz/2, z + dz/2] and counts with
    the part of that slab above the plane, w = clip((z + dz/2 - shift) / dz, 0, 1):

        U = sum_i w_i u_i / sum_i w_i,

    which for particles on their rows is (1 / (D - shift)) int_shift^D u dz of the rows'
    piecewise-constant profile. With shift = `Datum.shift(R_d)` (the datum above the
    zero-velocity plane) it is the mean over the stated depth H above the datum, the quantity
    that `jaxsph.datum.bulk_velocity` takes from the time-averaged profile and that a flume's U
    is compared with.

    Args:
      state, tags: particles [..., N] (a batch has its channels first).
      shift: the plane's height above the zero-velocity plane [...] [m] (one per channel).
      dz: the row spacing D / row_count(D, d_p) [...] [m] (one per channel).
    """
    fluid = (tags.kind == FLUID) & tags.active
    shift = jnp.asarray(shift, state.pos.dtype)[..., None]
    dz = jnp.asarray(dz, state.pos.dtype)[..., None]
    w = jnp.where(fluid, jnp.clip((state.pos[..., 1] + 0.5 * dz - shift) / dz, 0.0, 1.0), 0.0)
    return jnp.sum(w * state.vel[..., 0], -1) / jnp.sum(w, -1)


def steady_state(times, values, window: float, tol: float = 0.02):
    """The 2 % steady-state test of spec section 7 on a time series.

    The series is cut into successive windows of `window` seconds, counted back from its last
    time (so that the last window is the one a run's profiles average over, and no tail of the
    run escapes the test); the flow is steady once the window means differ by less than `tol`
    (relative). Returns (steady, t_steady, changes), with t_steady the end of the first window
    that passed (nan if none did).
    """
    t = np.asarray(times, float)
    v = np.asarray(values, float)
    if t.size == 0:
        return False, float("nan"), np.array([])
    n_windows = int(np.floor((t[-1] - t[0]) / window + 1e-9))
    edges = t[-1] - window * np.arange(n_windows, -1, -1)
    means = []
    for a, b in zip(edges[:-1], edges[1:], strict=False):
        sel = (t > a) & (t <= b)
        if sel.any():
            means.append(v[sel].mean())
    means = np.asarray(means)
    if means.size < 2:
        return False, float("nan"), np.array([])
    changes = np.abs(np.diff(means)) / np.maximum(np.abs(means[1:]), 1e-30)
    ok = np.flatnonzero(changes < tol)
    t_steady = float(edges[ok[0] + 2]) if ok.size else float("nan")
    return bool(changes[-1] < tol), t_steady, changes


def uniformity(station_u) -> float:
    """Largest relative difference of the station means (the 0.5 % uniformity test)."""
    s = np.asarray(station_u, float)
    return float((s.max(-1) - s.min(-1)) / np.abs(s.mean(-1)))


def log_law(z, u_star, ks, b_r: float = B_ROUGH):
    """Rough-wall log law u = u* ((1/kappa) ln(z / k_s) + B_r) (Eq. 21)."""
    return u_star * (np.log(np.asarray(z) / ks) / KAPPA + b_r)


def linear_stress(z, *, depth, slope, g: float = GRAVITY):
    """tau / rho = g H S0 (1 - z / H) (Eq. 22) [m^2/s^2]."""
    return g * depth * slope * (1.0 - np.asarray(z) / depth)


def log_law_reconstruction(*, depth, u_star, bulk_velocity, n: int = 2000):
    """k_s of the rough-wall log law (Eq. 21) whose depth mean over (0, H] equals U.

    Without clipping, (1/H) int_0^H ln(z/k_s) dz = ln(H/k_s) - 1, so
    k_s = H exp(-1 - kappa (U/u* - B_r)); the profile is then clipped at u >= 0 near the bed and
    k_s refined by bisection so that the clipped profile's mean is U to 1e-10. Returns k_s [m].
    """
    ks0 = depth * np.exp(-1.0 - KAPPA * (bulk_velocity / u_star - B_ROUGH))
    z = (np.arange(n) + 0.5) * depth / n

    def mean_u(ks):
        return np.mean(np.maximum(log_law(z, u_star, ks), 0.0))

    lo, hi = ks0 * 1e-3, ks0 * 1e3  # mean_u decreases with k_s
    for _ in range(200):
        mid = np.sqrt(lo * hi)
        if mean_u(mid) > bulk_velocity:
            lo = mid
        else:
            hi = mid
        if hi / lo - 1 < 1e-12:
            break
    return float(np.sqrt(lo * hi))


@dataclasses.dataclass(frozen=True)
class MeanVelocityObserver:
    """dt-weighted sum of the depth-mean velocity of the fluid and the time it covers: the loss
    of the gradient-horizon and memory benchmarks, sum / time (static and hashable)."""

    def init(self, state, tags, params):
        z = jnp.zeros((), state.rho.dtype)
        return {"sum": z, "time": z}

    def update(self, acc, state, tags, params, rates, dt, t_left):
        fluid = (tags.kind == FLUID) & tags.active
        ubar = jnp.sum(jnp.where(fluid, state.vel[:, 0], 0.0)) / jnp.sum(fluid)
        return {"sum": acc["sum"] + dt * ubar, "time": acc["time"] + dt}
