"""The cubic-spline kernel of Monaghan & Lattanzio (1985) in two dimensions.

W(r, h) = sigma * f(q),  q = r / h,  sigma = 10 / (7 pi h^2),
f(q) = 1 - 3/2 q^2 + 3/4 q^3      for 0 <= q < 1,
f(q) = 1/4 (2 - q)^3              for 1 <= q < 2,
f(q) = 0                          for q >= 2.

The gradient is returned as a scalar factor F(r) with grad_a W_ab = F(r_ab) r_ab, which keeps it
finite at r = 0 (F stays bounded there) and lets every pair term reuse one factor.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

SUPPORT = 2.0  # support radius in units of h


def sigma(h):
    """2D normalisation 10 / (7 pi h^2)."""
    return 10.0 / (7.0 * np.pi * h * h)


def w(r, h):
    """Kernel value W(r, h); r has any shape, h a scalar."""
    q = r / h
    inner = 1.0 - 1.5 * q**2 + 0.75 * q**3
    outer = 0.25 * jnp.clip(2.0 - q, 0.0) ** 3
    return sigma(h) * jnp.where(q < 1.0, inner, outer)


def grad_factor(r, h):
    """F(r) such that grad_a W_ab = F(|r_ab|) r_ab.

    F = W'(r) / r; with W'(r) = sigma/h * (-3 q + 9/4 q^2) for q < 1 this is
    sigma/h^2 * (-3 + 9/4 q), finite at r = 0, and sigma/h^2 * (-3/4 (2 - q)^2 / q) for 1 <= q < 2.
    """
    q = r / h
    q_safe = jnp.maximum(q, 1.0)  # the outer branch is only used for q >= 1
    inner = -3.0 + 2.25 * q
    outer = -0.75 * jnp.clip(2.0 - q, 0.0) ** 2 / q_safe
    return sigma(h) / (h * h) * jnp.where(q < 1.0, inner, outer)
