"""Momentum budgets of a particle state: the shear stress each term of the momentum equation
carries across horizontal planes or into the layer above them (`benchmarks/stress_budget.py`,
`benchmarks/consistency.py`).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.neighbors import NeighborList
from jaxsph.physics import pressure, viscosity
from jaxsph.physics.pairs import pair_geometry
from jaxsph.physics.rates import acceleration_terms, compute_rates
from jaxsph.state import FLUID, Config, Params, State, Tags


def layer_shear_stress(state: State, tags: Tags, nbrs: NeighborList, params: Params,
                       cfg: Config, planes):
    """The shear stress each term carries into the layer of fluid above each plane, for any
    scheme: tau_k(z0) / rho_0 = -sum_{a fluid, z_a >= z0} m a_x^k / (rho_0 L), the x-force per
    unit bed length that term k exerts on the fluid above z0, reversed (what that fluid exerts on
    the rest). For pairwise antisymmetric forces (scheme "k17") the forces within the layer cancel
    and this is `plane_shear_stress`; the corrected pressure term of scheme "consistent" is not
    pairwise, and this is the form in which its budget still closes: a steady uniform flow has
    sum_k tau_k(z0) + the Reynolds stress = g_x (mass above z0) / (rho_0 L), "weight_above".

    Returns a dict of [P] arrays: "pressure", "sps", "laminar", "drag" and "weight_above".
    """
    terms = acceleration_terms(state, tags, nbrs, params, cfg)
    fluid = (tags.kind == FLUID) & tags.active
    z = state.pos[:, 1]
    planes = jnp.asarray(planes, z.dtype)
    above = fluid[None, :] & (z[None, :] >= planes[:, None])  # [P, N]
    scale = params.mass / (cfg.rho0 * params.length)
    out = {k: -scale * jnp.sum(jnp.where(above, a[None, :, 0], 0.0), 1) for k, a in terms.items()}
    out["weight_above"] = params.gravity[0] * scale * jnp.sum(above, 1)
    return out


def plane_shear_stress(state: State, tags: Tags, nbrs: NeighborList, params: Params,
                       cfg: Config, planes):
    """The shear stress that the pair forces carry across horizontal planes, by term.

    For each plane z0 (an array [P]), the x-force per unit bed length that the fluid particles
    at z >= z0 exert, through the pair terms of the momentum equation, on every particle below
    z0, divided by rho_0: tau_xz / rho [m^2/s^2] in the Irving-Kirkwood (plane-crossing) sense.
    A steady uniform flow must carry the weight of the water above each plane along the slope
    this way and by advection (the Reynolds stress, `diagnostics.ProfileObserver`), so the sum
    tells where the momentum goes. On a lattice, pressure carries no shear stress (its pair forces
    cancel by symmetry); on a disordered arrangement it can.

    Returns a dict of [P] arrays: "pressure", "sps", "laminar" (the three pair terms) and
    "weight_above", g_x times the fluid mass above the plane per unit length over rho_0 (what a
    steady flow's total stress must equal).
    """
    if cfg.ghost_capacity or cfg.consistent:
        raise ValueError("plane_shear_stress sums pairwise forces of the k17 scheme without"
                         " ghosts; use layer_shear_stress for this configuration")
    pos, vel, rho = state
    fluid = (tags.kind == FLUID) & tags.active
    pairs = pair_geometry(pos, nbrs, params.length, cfg)
    tau = compute_rates(state, tags, nbrs, params, cfg).tau  # tau / rho, as in the momentum sum
    m = params.mass
    j = pairs.j
    p_r2 = pressure.equation_of_state(rho, rho0=cfg.rho0, c0=cfg.sound_speed) / (rho * rho)
    sxx, sxz = tau[:, 0] / rho, tau[:, 1] / rho
    vc = viscosity.laminar_pair_coefficient(rho, rho[j], pairs.r2, nu=params.nu,
                                            eta2=cfg.eta2_factor * cfg.h**2)
    du = vel[j, 0] - vel[:, 0]
    scale = m * m * pairs.f / (cfg.rho0 * params.length)  # force on a from b, per L rho_0
    force = {
        "pressure": -scale * (p_r2 + p_r2[j]) * pairs.rx,
        "sps": scale * ((sxx + sxx[j]) * pairs.rx + (sxz + sxz[j]) * pairs.rz),
        "laminar": -scale * vc * du,
    }
    z = pos[:, 1]
    planes = jnp.asarray(planes, z.dtype)
    above = fluid[None, :] & (z[None, :] >= planes[:, None])  # [P, N]: a above the plane
    below = z[j][None] < planes[:, None, None]  # [P, K, N]: its neighbour b below
    cross = above[:, None, :] & below & pairs.valid[None]
    out = {k: -jnp.sum(jnp.where(cross, f[None], 0.0), (1, 2)) for k, f in force.items()}
    out["weight_above"] = params.gravity[0] * m * jnp.sum(above, 1) / (cfg.rho0 * params.length)
    return out
