"""What a run records: each particle row's time averages (`RowObserver`), the profile and the
bulk velocity above the datum read from them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import FLUID, row_count
from jaxsph.datum import bulk_velocity
from jaxsph.runner import ChannelSpec

_ROW_SUM = ("running dt-weighted sum, over the steps of the averaging window taken so far, of the"
            " fluid particles' {what} in each particle row (RowObserver; bin k is row k + 1)")

# (units, meaning) of a bucket checkpoint's accumulator, beside each dataset (`jaxsph.io`)
ROW_ACCUM = {
    "checkpoint/accum/window": ("s", "length of the averaging window: steps with at most this"
                                     " much simulated time left are counted"),
    "checkpoint/accum/w": ("s", _ROW_SUM.format(what="count (particle-seconds)")),
    "checkpoint/accum/wu": ("m", _ROW_SUM.format(what="streamwise velocity u")),
    "checkpoint/accum/wz": ("m s", _ROW_SUM.format(what="elevation z above the zero-velocity"
                                                        " plane")),
    "checkpoint/accum/wdudz": ("1", _ROW_SUM.format(what="SPH du/dz")),
    "checkpoint/accum/wtau": ("m^2/s", _ROW_SUM.format(what="SPS shear stress tau_xz / rho")),
}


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
