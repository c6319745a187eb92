"""Streamwise boundaries other than periodic ends (spec section 5).

    inflow_outflow: the paper's inflow/outflow buffers (section 2.3.1), an `open_channel` scene
    builder, the `InflowOutflow` hook of the compiled loop and a `FluxObserver` for the
    volume-flux check.
"""

from jaxsph.boundaries.inflow_outflow import (
    LAYERS,
    FluxObserver,
    InflowOutflow,
    OpenChannel,
    default_spare,
    flux_balance,
    open_channel,
)

__all__ = [
    "LAYERS", "FluxObserver", "InflowOutflow", "OpenChannel", "default_spare", "flux_balance",
    "open_channel",
]
