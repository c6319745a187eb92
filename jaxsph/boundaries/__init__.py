"""Streamwise boundaries other than periodic ends (spec section 5).

    inflow_outflow  the paper's inflow/outflow buffers (section 2.3.1): the `InflowOutflow` hook
                    of the compiled loop
    open_channel    the `open_channel` scene builder: a channel with those buffers at its ends
    flux            `FluxObserver` and `flux_balance`, the volume-flux check
"""

from jaxsph.boundaries.flux import FluxObserver, flux_balance
from jaxsph.boundaries.inflow_outflow import LAYERS, InflowOutflow
from jaxsph.boundaries.open_channel import OpenChannel, default_spare, open_channel

__all__ = [
    "LAYERS", "FluxObserver", "InflowOutflow", "OpenChannel", "default_spare", "flux_balance",
    "open_channel",
]
