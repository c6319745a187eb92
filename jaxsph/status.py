"""Bit-flag status codes returned by the compiled loop (one int32 per scene in a batch).

Capacity flags mean the chunk's results are invalid and the host reruns it with more room; the
instability flags mean the scene stopped (its last good state is kept) and the host reports why.
"""

from __future__ import annotations

OK = 0
CELL_OVERFLOW = 1 << 0  # a grid column gave a particle more candidates than cell_capacity
NEIGHBOR_OVERFLOW = 1 << 1  # a particle had more neighbours than max_neighbors
SKIN_EXCEEDED = 1 << 2  # a particle moved more than skin / 2 between list rebuilds
NONFINITE = 1 << 3  # a position, velocity or density became NaN or infinite
DENSITY_BOUND = 1 << 4  # |rho / rho0 - 1| exceeded Config.density_bound
LEFT_DOMAIN = 1 << 5  # a particle left the neighbour grid's box
BUFFER_EXHAUSTED = 1 << 6  # no inactive slot was left for a new inflow particle
PROBE_OVERFLOW = 1 << 7  # more fluid particles near the inlet probes than the pre-selection holds
GHOST_OVERFLOW = 1 << 8  # more fluid particles near the free surface than there are ghost slots

CAPACITY = (CELL_OVERFLOW | NEIGHBOR_OVERFLOW | SKIN_EXCEEDED | BUFFER_EXHAUSTED | PROBE_OVERFLOW
            | GHOST_OVERFLOW)
UNSTABLE = NONFINITE | DENSITY_BOUND | LEFT_DOMAIN

_NAMES = {
    CELL_OVERFLOW: "neighbour-grid column overflow",
    NEIGHBOR_OVERFLOW: "neighbour-list overflow",
    SKIN_EXCEEDED: "a particle moved further than half the neighbour skin between rebuilds",
    NONFINITE: "non-finite position, velocity or density",
    DENSITY_BOUND: "density deviation beyond the bound (weak compressibility broken)",
    LEFT_DOMAIN: "a particle left the domain",
    BUFFER_EXHAUSTED: "no free slot left for a new inflow particle",
    PROBE_OVERFLOW: "the inlet probes' pre-selection of fluid particles overflowed",
    GHOST_OVERFLOW: "more fluid particles near the free surface than surface-ghost slots",
}


def describe(flags: int) -> str:
    """Human-readable list of the causes set in `flags`."""
    flags = int(flags)
    if flags == OK:
        return "ok"
    return "; ".join(name for bit, name in _NAMES.items() if flags & bit)
