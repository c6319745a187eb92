"""jaxsph: differentiable 2D weakly compressible SPH for open-channel flow over rough beds.

Public API (what `calibration/` and users import):
    scenes:    channel, poiseuille, slab, Scene
    datum:     Datum (where a stated depth and a profile's z are referred), datum.bulk_velocity
    state:     State, Tags, Params, Config, make_params, FLUID, BED, INFLOW, OUTFLOW
    running:   simulate, check_stable, Result, UnstableRunError, Observer, make_step, make_chunk
    tangents:  forward-mode derivatives of a run (`simulate(..., tangent=tangents.directions(...))`)
    physics:   shape_function, mixing_length, eddy_viscosity, kernels
"""

from jaxsph import datum, kernels, status, tangents
from jaxsph.datum import Datum
from jaxsph.integrate import Carry, Observer, init_carry, make_chunk, make_step
from jaxsph.neighbors import NeighborList
from jaxsph.neighbors import build as build_neighbors
from jaxsph.physics.rates import compute_rates, shepard_density
from jaxsph.physics.roughness import drag_acceleration, shape_function
from jaxsph.physics.turbulence import KAPPA, TURBULENCE_MODELS, eddy_viscosity, mixing_length
from jaxsph.scenes import Scene, channel, poiseuille, slab
from jaxsph.simulate import Result, UnstableRunError, check_stable, grow, simulate
from jaxsph.state import (
    BED,
    FLUID,
    GRAVITY,
    INFLOW,
    NU0,
    OUTFLOW,
    RHO0,
    Config,
    Params,
    State,
    Tags,
    make_params,
    row_count,
)

__version__ = "0.1.0"

__all__ = [
    "BED", "Carry", "Config", "Datum", "FLUID", "GRAVITY", "INFLOW", "KAPPA", "NU0", "NeighborList",
    "OUTFLOW", "Observer", "Params", "RHO0", "Result", "Scene", "State", "TURBULENCE_MODELS",
    "Tags", "UnstableRunError", "build_neighbors", "channel", "check_stable", "compute_rates",
    "datum", "drag_acceleration", "eddy_viscosity", "grow", "init_carry", "kernels", "make_chunk",
    "make_params", "make_step", "mixing_length", "poiseuille", "row_count", "shape_function",
    "shepard_density",
    "simulate", "slab", "status", "tangents",
]
