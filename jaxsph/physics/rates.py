"""The right-hand side of the particle equations: d rho / dt (Eq. 16) and du / dt (Eq. 17).

Two passes over the neighbour list per evaluation:
1. velocity gradient (du_i/dx_j)_a = sum_b V_b (u_b - u_a)_i (grad_a W_ab)_j, from which both the
   continuity equation (d rho_a / dt = -rho_a tr(du/dx), algebraically identical to Eq. 16) and the
   SPS stress follow;
2. the momentum sum: pressure, laminar viscosity and SPS stress in one pass, since all three are
   m_b F_ab times a pair vector, plus gravity and roughness drag.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsph import kernels
from jaxsph.neighbors import NeighborList, minimum_image
from jaxsph.physics import pressure, roughness, turbulence, viscosity
from jaxsph.state import BED, FLUID, INFLOW, OUTFLOW, Config, Params, State, Tags


class Pairs(NamedTuple):
    """Pair geometry of one evaluation, neighbour-major [K, N] each (the sums over neighbours run
    along the leading axis, so the particle axis stays contiguous and vectorises); invalid pairs
    have f = 0, which zeroes every pair term."""

    j: jax.Array  # neighbour index, clamped into range
    rx: jax.Array  # x_a - x_b (minimum image)
    rz: jax.Array  # z_a - z_b
    r2: jax.Array  # |r_ab|^2
    f: jax.Array  # F_ab, grad_a W_ab = F_ab r_ab; zero outside the support or for padding
    valid: jax.Array  # bool, a real neighbour within the kernel support


class Rates(NamedTuple):
    """Time derivatives and the quantities the time step and diagnostics need."""

    drho: jax.Array  # [N]
    acc: jax.Array  # [N, 2]
    nu_t: jax.Array  # [N] eddy viscosity
    grad_u: jax.Array  # [N, 4]: du/dx, du/dz, dw/dx, dw/dz
    tau: jax.Array  # [N, 3] SPS stress / rho: xx, xz, zz
    drag: jax.Array  # [N, 2] roughness drag acceleration


def pair_geometry(pos, nbrs: NeighborList, length, cfg: Config) -> Pairs:
    n = pos.shape[0]
    j = jnp.minimum(nbrs.idx, n - 1)  # [K, N]
    x, z = pos[:, 0], pos[:, 1]
    rx = minimum_image(x - x[j], length, cfg.periodic)
    rz = z - z[j]
    r2 = rx * rx + rz * rz
    h = cfg.h
    valid = (nbrs.idx < n) & (r2 < (kernels.SUPPORT * h) ** 2)
    r = jnp.sqrt(jnp.where(valid, r2, h * h))  # guarded: padding pairs may sit at r = 0
    f = jnp.where(valid, kernels.grad_factor(r, h), 0.0)
    return Pairs(j=j, rx=rx, rz=rz, r2=r2, f=f, valid=valid)


def velocity_gradient(vel, volume, pairs: Pairs):
    """(du_i/dx_j)_a = sum_b V_b (u_b - u_a)_i (grad_a W_ab)_j, V_b = m_b / rho_b.

    Returns [N, 4] (du/dx, du/dz, dw/dx, dw/dz) and the pair velocity differences u_b - u_a.
    """
    u, w = vel[:, 0], vel[:, 1]
    du = u[pairs.j] - u
    dw = w[pairs.j] - w
    wgt = volume[pairs.j] * pairs.f
    gx, gz = wgt * pairs.rx, wgt * pairs.rz
    grad = jnp.stack(
        [jnp.sum(du * gx, 0), jnp.sum(du * gz, 0), jnp.sum(dw * gx, 0), jnp.sum(dw * gz, 0)], -1
    )
    return grad, du, dw


def compute_rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config):
    """Evaluates Eqs. 16 and 17 for every particle (see `_rates`)."""
    return _rates(state, tags, nbrs, params, cfg, None)[1]


def drift_rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config, dt):
    """One evaluation that also advances the density: rho' = rho + dt drho (fluid and bed), drho
    from this state's velocity gradient (pass 1), and the momentum equation evaluated with rho'
    (pass 2). Returns (rho', rates). This staggers density against velocity as the leapfrog
    integrator needs: density drifts with the half-step velocity like a position, so the
    acoustic (density-velocity) oscillation is integrated by the Stormer-Verlet scheme, which
    is stable, instead of by simultaneous explicit updates, which amplify it.
    """
    return _rates(state, tags, nbrs, params, cfg, dt)


def _rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config, dt):
    """Evaluates Eqs. 16 and 17 for every particle; with dt, also advances the density (above).

    Fluid particles get the full momentum equation; bed (dummy) particles get only the continuity
    equation (their velocity is zero and fixed) and carry no SPS stress (the spec's **Choice**);
    buffer particles get nothing (their equations are not solved).

    The pressure and SPS terms are summed as one stress: with s = (tau - P I) / rho^2,
    -sum m (P_a/rho_a^2 + P_b/rho_b^2) grad W + sum m (tau_a/rho_a^2 + tau_b/rho_b^2) . grad W
    = sum m (s_a + s_b) . grad W, the same sums in one pass with three gathered components.
    """
    pos, vel, rho = state
    fluid = (tags.kind == FLUID) & tags.active
    solid = (tags.kind == BED) & tags.active
    pairs = pair_geometry(pos, nbrs, params.length, cfg)
    m = params.mass

    # pass 1: velocity gradient -> continuity and SPS stress
    grad_u, du, dw = velocity_gradient(vel, m / rho, pairs)
    drho = jnp.where(fluid | solid, -rho * (grad_u[:, 0] + grad_u[:, 3]), 0.0)
    if dt is not None:
        rho = rho + dt * drho  # drho is zero where the density does not evolve
    strain = turbulence.strain_rate_magnitude(*grad_u.T)
    nu_t = turbulence.eddy_viscosity(
        cfg.turbulence, strain, pos[:, 1], depth=params.depth, dp=cfg.dp,
        wake=params.wake, cs=params.cs,
    )
    # buffer particles carry the SPS stress of their own velocity field (their equations are not
    # solved, but fluid next to them would otherwise see a one-sided stress sum); bed: none
    buffer = ((tags.kind == INFLOW) | (tags.kind == OUTFLOW)) & tags.active
    nu_t = jnp.where(fluid | buffer, nu_t, 0.0)
    tau = jnp.stack(turbulence.sps_stress_over_rho(nu_t, *grad_u.T), -1)  # tau / rho

    # pass 2: momentum, pressure + SPS as one stress, laminar viscosity beside it
    p = pressure.equation_of_state(rho, rho0=cfg.rho0, c0=cfg.sound_speed)
    p_r2 = p / (rho * rho)
    inv_rho = 1.0 / rho
    sxx = tau[:, 0] * inv_rho - p_r2
    sxz = tau[:, 1] * inv_rho
    szz = tau[:, 2] * inv_rho - p_r2
    j = pairs.j
    cxx, cxz, czz = sxx + sxx[j], sxz + sxz[j], szz + szz[j]
    vc = viscosity.laminar_pair_coefficient(
        rho, rho[j], pairs.r2, nu=params.nu, eta2=cfg.eta2_factor * cfg.h**2
    )
    mf = m * pairs.f
    # u_ab = u_a - u_b = -du
    ax = jnp.sum(mf * (cxx * pairs.rx + cxz * pairs.rz - vc * du), 0)
    az = jnp.sum(mf * (cxz * pairs.rx + czz * pairs.rz - vc * dw), 0)
    acc = jnp.stack([ax, az], -1) + params.gravity

    if cfg.drag:
        drag = roughness.drag_acceleration(
            vel, pos[:, 1], rd=params.rd, ds=params.sphere_diameter, dp=cfg.dp, cd=params.cd
        )
    else:
        drag = jnp.zeros_like(vel)
    drag = jnp.where(fluid[:, None], drag, 0.0)
    acc = jnp.where(fluid[:, None], acc + drag, 0.0)
    return rho, Rates(drho=drho, acc=acc, nu_t=nu_t, grad_u=grad_u, tau=tau, drag=drag)


def shepard_density(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config):
    """Shepard filter rho_a = sum_b m_b W_ab / sum_b (m_b / rho_b) W_ab, the sums including b = a.

    Applied to fluid and bed particles; buffer particles keep their density.
    """
    pos, _, rho = state
    pairs = pair_geometry(pos, nbrs, params.length, cfg)
    h = cfg.h
    wab = jnp.where(pairs.valid, kernels.w(jnp.sqrt(jnp.where(pairs.valid, pairs.r2, 0.0)), h), 0.0)
    w0 = kernels.w(jnp.zeros((), rho.dtype), h)
    num = w0 + jnp.sum(wab, 0)  # uniform mass: m cancels
    den = w0 / rho + jnp.sum(wab / rho[pairs.j], 0)
    apply = tags.active & ((tags.kind == FLUID) | (tags.kind == BED))
    return jnp.where(apply, num / den, rho)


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
