"""Kernel-gradient sums of a pass: the velocity gradient and the kernel gradient correction of
the consistent scheme (spec section 10; Bonet & Lok 1999), as pair arrays for `pairs.pair_sums`.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.physics.pairs import Pairs, pair_sums


def velocity_gradient_terms(vel, volume, pairs: Pairs, vel_nb=None):
    """The pair arrays whose neighbour sums are (du_i/dx_j)_a = sum_b V_b (u_b - u_a)_i
    (grad_a W_ab)_j, V_b = m_b / rho_b, in the order du/dx, du/dz, dw/dx, dw/dz.

    vel [N, 2] of the targets; vel_nb and volume those of the neighbour slots (vel_nb default
    vel). Returns the four arrays and the pair velocity differences u_b - u_a."""
    vel_nb = vel if vel_nb is None else vel_nb
    u, w = vel[:, 0], vel[:, 1]
    du = pairs.of(vel_nb[:, 0]) - u
    dw = pairs.of(vel_nb[:, 1]) - w
    wgt = pairs.of(volume) * pairs.f
    gx, gz = wgt * pairs.rx, wgt * pairs.rz
    return [du * gx, du * gz, dw * gx, dw * gz], du, dw


def velocity_gradient(vel, volume, pairs: Pairs, vel_nb=None):
    """(du_i/dx_j)_a as [N, 4] (du/dx, du/dz, dw/dx, dw/dz; `velocity_gradient_terms`), and
    the pair velocity differences u_b - u_a."""
    terms, du, dw = velocity_gradient_terms(vel, volume, pairs, vel_nb)
    return jnp.stack(pair_sums(*terms), -1), du, dw


def correction_terms(volume, pairs: Pairs):
    """The pair arrays whose neighbour sums are M_a = sum_b V_b (x_b - x_a) (x) grad_a W_ab
    (xx, xz, zz; M is symmetric since grad W is along r), for `correction_matrix`."""
    wgt = -pairs.of(volume) * pairs.f
    return [wgt * pairs.rx * pairs.rx, wgt * pairs.rx * pairs.rz, wgt * pairs.rz * pairs.rz]


def correction_matrix(mxx, mxz, mzz, apply):
    """Kernel gradient correction L_a = M_a^-1 (Bonet & Lok 1999) from the sums of
    `correction_terms`, as [N, 3] (L_xx, L_xz, L_zz).

    L sum_b V_b (phi_b - phi_a) grad_a W_ab is then exact for any linear phi, on any arrangement.
    Where `apply` is False, or M is ill-conditioned (det M < 0.25 where a complete support gives
    about 1: an isolated particle), L is the identity, so the raw sum is used; the switch is a
    `where`, which gradients pass through.
    """
    det = mxx * mzz - mxz * mxz
    ok = apply & (det > 0.25)
    inv = 1.0 / jnp.where(ok, det, 1.0)
    one = jnp.ones_like(det)
    return jnp.stack([jnp.where(ok, mzz * inv, one), jnp.where(ok, -mxz * inv, 0.0),
                      jnp.where(ok, mxx * inv, one)], -1)


def corrected(corr, gx, gz):
    """L (gx, gz) for a raw gradient sum (gx, gz) [N] each."""
    return corr[:, 0] * gx + corr[:, 1] * gz, corr[:, 1] * gx + corr[:, 2] * gz
