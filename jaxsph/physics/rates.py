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
from jaxsph.state import BED, FLUID, Config, Params, State, Tags


class Pairs(NamedTuple):
    """Pair geometry of one evaluation, [N, K] each; invalid pairs have f = 0."""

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
    j = jnp.minimum(nbrs.idx, n - 1)
    rx = minimum_image(pos[:, None, 0] - pos[j, 0], length, cfg.periodic)
    rz = pos[:, None, 1] - pos[j, 1]
    r2 = rx * rx + rz * rz
    h = cfg.h
    valid = (nbrs.idx < n) & (r2 < (kernels.SUPPORT * h) ** 2)
    r = jnp.sqrt(jnp.where(valid, r2, h * h))  # guarded: padding pairs may sit at r = 0
    f = jnp.where(valid, kernels.grad_factor(r, h), 0.0)
    return Pairs(j=j, rx=rx, rz=rz, r2=r2, f=f, valid=valid)


def velocity_gradient(vel, rho, pairs: Pairs, mass):
    """(du_i/dx_j)_a = sum_b (m_b / rho_b) (u_b - u_a)_i (grad_a W_ab)_j, as [N, 4] (xx, xz, zx, zz)."""
    vb = mass / rho[pairs.j]
    du = vel[pairs.j, 0] - vel[:, None, 0]
    dw = vel[pairs.j, 1] - vel[:, None, 1]
    wgt = vb * pairs.f
    gx, gz = wgt * pairs.rx, wgt * pairs.rz
    return jnp.stack(
        [jnp.sum(du * gx, 1), jnp.sum(du * gz, 1), jnp.sum(dw * gx, 1), jnp.sum(dw * gz, 1)], -1
    )


def compute_rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config):
    """Evaluates Eqs. 16 and 17 for every particle.

    Fluid particles get the full momentum equation; bed (dummy) particles get only the continuity
    equation (their velocity is zero and fixed) and carry no SPS stress (the spec's **Choice**);
    buffer particles get nothing (their equations are not solved).
    """
    pos, vel, rho = state
    fluid = (tags.kind == FLUID) & tags.active
    solid = (tags.kind == BED) & tags.active
    pairs = pair_geometry(pos, nbrs, params.length, cfg)
    m = params.mass

    # pass 1: velocity gradient -> continuity and SPS stress
    grad_u = velocity_gradient(vel, rho, pairs, m)
    drho = jnp.where(fluid | solid, -rho * (grad_u[:, 0] + grad_u[:, 3]), 0.0)
    strain = turbulence.strain_rate_magnitude(*grad_u.T)
    nu_t = turbulence.eddy_viscosity(
        cfg.turbulence, strain, pos[:, 1], depth=params.depth, dp=cfg.dp,
        wake=params.wake, cs=params.cs,
    )
    nu_t = jnp.where(fluid, nu_t, 0.0)
    tau = jnp.stack(turbulence.sps_stress_over_rho(nu_t, *grad_u.T), -1)  # tau / rho

    # pass 2: momentum. Per-particle factors first, then one sum over the pairs.
    p = pressure.equation_of_state(rho, rho0=cfg.rho0, c0=cfg.sound_speed)
    p_r2 = p / (rho * rho)
    t_r2 = tau / rho[:, None]  # (tau / rho) / rho = tau / rho^2
    j = pairs.j
    pc = pressure.pressure_pair_coefficient(p_r2[:, None], p_r2[j])
    vc = viscosity.laminar_pair_coefficient(
        rho[:, None], rho[j], pairs.r2, nu=params.nu, eta2=cfg.eta2_factor * cfg.h**2
    )
    txx = t_r2[:, None, 0] + t_r2[j, 0]
    txz = t_r2[:, None, 1] + t_r2[j, 1]
    tzz = t_r2[:, None, 2] + t_r2[j, 2]
    ux = vel[:, None, 0] - vel[j, 0]
    uz = vel[:, None, 1] - vel[j, 1]
    mf = m * pairs.f
    ax = jnp.sum(mf * (-pc * pairs.rx + txx * pairs.rx + txz * pairs.rz + vc * ux), 1)
    az = jnp.sum(mf * (-pc * pairs.rz + txz * pairs.rx + tzz * pairs.rz + vc * uz), 1)
    acc = jnp.stack([ax, az], -1) + params.gravity

    if cfg.drag:
        drag = roughness.drag_acceleration(
            vel, pos[:, 1], rd=params.rd, ds=params.sphere_diameter, dp=cfg.dp, cd=params.cd
        )
    else:
        drag = jnp.zeros_like(vel)
    drag = jnp.where(fluid[:, None], drag, 0.0)
    acc = jnp.where(fluid[:, None], acc + drag, 0.0)
    return Rates(drho=drho, acc=acc, nu_t=nu_t, grad_u=grad_u, tau=tau, drag=drag)


def shepard_density(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config):
    """Shepard filter rho_a = sum_b m_b W_ab / sum_b (m_b / rho_b) W_ab, the sums including b = a.

    Applied to fluid and bed particles; buffer particles keep their density.
    """
    pos, _, rho = state
    pairs = pair_geometry(pos, nbrs, params.length, cfg)
    h = cfg.h
    wab = jnp.where(pairs.valid, kernels.w(jnp.sqrt(jnp.where(pairs.valid, pairs.r2, 0.0)), h), 0.0)
    w0 = kernels.w(jnp.zeros(()), h)
    num = w0 + jnp.sum(wab, 1)  # uniform mass: m cancels
    den = w0 / rho + jnp.sum(wab / rho[pairs.j], 1)
    apply = tags.active & ((tags.kind == FLUID) | (tags.kind == BED))
    return jnp.where(apply, num / den, rho)
