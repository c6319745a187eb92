"""The open channel's volume-flux check: `FluxObserver` counts what enters and leaves, and
`flux_balance` compares them (the paper's check of its inflow/outflow buffers).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxsph.state import (
    FLUID,
    INFLOW,
    OUTFLOW,
)


@dataclasses.dataclass(frozen=True)
class FluxObserver:
    """Counts the particles through the inlet (INFLOW -> FLUID) and outlet (FLUID -> OUTFLOW).

    It keeps the previous step's tags in its accumulator and compares: a slot that was an active
    INFLOW particle and is now FLUID came in; one that was an active FLUID particle and is now
    OUTFLOW went out. Each carries the volume m / rho it had then. Also tracks the range of the
    active and fluid counts. An optional inner observer (e.g. diagnostics.ProfileObserver) runs
    beside it, its accumulator under "inner".

    Attributes:
      inner: another observer, or None (static).
      window: count only the last `window` seconds of the run (data, not static).
    """

    inner: object = None
    window: float = dataclasses.field(default=float("inf"), compare=False, hash=False)

    def init(self, state, tags, params):
        dt = state.rho.dtype
        zf, zi = jnp.zeros((), dt), jnp.zeros((), jnp.int32)
        n_act = jnp.sum(tags.active).astype(jnp.int32)
        n_fl = jnp.sum(tags.active & (tags.kind == FLUID)).astype(jnp.int32)
        return {
            "window": jnp.asarray(min(self.window, 1e30), dt),
            "kind": tags.kind, "active": tags.active,
            "time": zf, "vol_in": zf, "vol_out": zf, "n_in": zi, "n_out": zi,
            "n_active_min": n_act, "n_active_max": n_act,
            "n_fluid_min": n_fl, "n_fluid_max": n_fl,
            "inner": None if self.inner is None else self.inner.init(state, tags, params),
        }

    def update(self, acc, state, tags, params, rates, dt, t_left):
        on = t_left <= acc["window"]
        was_in = acc["active"] & (acc["kind"] == INFLOW)
        was_fluid = acc["active"] & (acc["kind"] == FLUID)
        came = was_in & tags.active & (tags.kind == FLUID) & on
        went = was_fluid & (tags.kind == OUTFLOW) & on  # removed in the same step counts too
        vol = params.mass / state.rho
        n_act = jnp.sum(tags.active).astype(jnp.int32)
        n_fl = jnp.sum(tags.active & (tags.kind == FLUID)).astype(jnp.int32)
        new = dict(acc)
        new["kind"], new["active"] = tags.kind, tags.active
        new["time"] = acc["time"] + jnp.where(on, dt, 0.0)
        new["vol_in"] = acc["vol_in"] + jnp.sum(jnp.where(came, vol, 0.0))
        new["vol_out"] = acc["vol_out"] + jnp.sum(jnp.where(went, vol, 0.0))
        new["n_in"] = acc["n_in"] + jnp.sum(came).astype(jnp.int32)
        new["n_out"] = acc["n_out"] + jnp.sum(went).astype(jnp.int32)
        new["n_active_min"] = jnp.minimum(acc["n_active_min"], n_act)
        new["n_active_max"] = jnp.maximum(acc["n_active_max"], n_act)
        new["n_fluid_min"] = jnp.minimum(acc["n_fluid_min"], n_fl)
        new["n_fluid_max"] = jnp.maximum(acc["n_fluid_max"], n_fl)
        if self.inner is not None:
            new["inner"] = self.inner.update(acc["inner"], state, tags, params, rates, dt, t_left)
        return new


def flux_balance(result_or_accum) -> dict:
    """Volume fluxes through the inlet and outlet from a `FluxObserver` accumulator (numpy).

    Args:
      result_or_accum: a `simulate` Result run with a FluxObserver, or its accumulator.

    Returns:
      dict with q_in, q_out (volume flux per unit width [m^2/s]), imbalance
      (q_in - q_out) / ((q_in + q_out) / 2), the particle counts n_in and n_out, the counted
      time [s], and the ranges of the active and fluid counts.
    """
    acc = getattr(result_or_accum, "accum", result_or_accum)
    get = lambda k: np.asarray(acc[k], np.float64)  # noqa: E731
    t = get("time")
    with np.errstate(invalid="ignore", divide="ignore"):
        q_in, q_out = get("vol_in") / t, get("vol_out") / t
        imbalance = (q_in - q_out) / (0.5 * (q_in + q_out))
    return {
        "q_in": q_in, "q_out": q_out, "imbalance": imbalance,
        "n_in": np.asarray(acc["n_in"]), "n_out": np.asarray(acc["n_out"]), "time": t,
        "n_active": (np.asarray(acc["n_active_min"]), np.asarray(acc["n_active_max"])),
        "n_fluid": (np.asarray(acc["n_fluid_min"]), np.asarray(acc["n_fluid_max"])),
    }
