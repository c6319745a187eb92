"""Sub-particle-scale turbulence: eddy viscosity models and the SPS stress (Eqs. 4 to 10).

These are pointwise functions of the velocity gradient and the elevation, shared by the particle
solver and the reduced column models so that both use exactly the same closure.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

KAPPA = 0.41  # von Karman constant
TURBULENCE_MODELS = ("mixing-length", "smagorinsky", "none")


def check_turbulence_model(name: str) -> str:
    if name not in TURBULENCE_MODELS:
        raise ValueError(f"unknown turbulence model {name!r}; expected one of {TURBULENCE_MODELS}")
    return name


def mixing_length(z, depth, wake=0.0):
    """Mixing length of Nezu & Rodi (1986), Eq. 9, and its wake-free form, Eq. 10.

    l_m / H = kappa sqrt(1 - xi) / (1 / xi + pi Pi sin(pi xi)),  xi = z / H.
    With Pi = 0 this is l_m = kappa z sqrt(1 - z / H) (Eq. 10). l_m = 0 outside 0 < z < H.

    Args:
      z: elevations above the numerical bed, any shape [m].
      depth: flow depth H [m].
      wake: Coles' wake parameter Pi [-].
    """
    xi = z / depth
    inside = (xi > 0.0) & (xi < 1.0)
    xi_s = jnp.where(inside, xi, 0.5)
    lm = depth * KAPPA * jnp.sqrt(1.0 - xi_s) / (1.0 / xi_s + np.pi * wake * jnp.sin(np.pi * xi_s))
    return jnp.where(inside, lm, 0.0)


def strain_rate_magnitude(dudx, dudz, dwdx, dwdz, eps=1e-30):
    """|S| = sqrt(2 S_ij S_ij) (the spec's **Choice**), equal to |du/dz| in simple shear.

    The small eps keeps the gradient of the square root finite at zero strain.
    """
    sxz = 0.5 * (dudz + dwdx)
    s2 = dudx * dudx + dwdz * dwdz + 2.0 * sxz * sxz
    return jnp.sqrt(2.0 * s2 + eps)


def eddy_viscosity(model: str, strain, z, *, depth, dp, wake=0.0, cs=0.15):
    """Eddy viscosity nu_t [m^2/s] of the chosen model.

    - "mixing-length": nu_t = l_m^2 |S| (Eq. 8) with l_m from Eq. 9 / 10.
    - "smagorinsky": nu_t = (C_s Delta)^2 |S| (Eq. 7), Delta = d_p.
    - "none": nu_t = 0.

    Args:
      model: one of TURBULENCE_MODELS (static).
      strain: |S| [1/s], any shape.
      z: elevations [m], same shape as strain.
    """
    if model == "mixing-length":
        lm = mixing_length(z, depth, wake)
        return lm * lm * strain
    elif model == "smagorinsky":
        return (cs * dp) ** 2 * strain
    elif model == "none":
        return jnp.zeros_like(strain)
    else:
        raise ValueError(f"unknown turbulence model {model!r}; expected one of {TURBULENCE_MODELS}")


def sps_stress_over_rho(nu_t, dudx, dudz, dwdx, dwdz):
    """tau_ij / rho = 2 nu_t S_ij - (2/3) k delta_ij (Eq. 4), k = nu_t (du_i/dx_i + du_j/dx_j)
    (Eq. 6).

    Eq. 6 is implemented as printed (the spec's **Choice**): k = 2 nu_t div(u), which is near
    zero in nearly incompressible flow (`tests/test_dynamics.py` checks that it stays negligible
    in a shear flow).

    Returns:
      (txx, txz, tzz): the three independent components of tau / rho [m^2/s^2].
    """
    div = dudx + dwdz
    k = nu_t * 2.0 * div
    iso = (2.0 / 3.0) * k
    txx = 2.0 * nu_t * dudx - iso
    tzz = 2.0 * nu_t * dwdz - iso
    txz = nu_t * (dudz + dwdx)
    return txx, txz, tzz


def harmonic_mean(a, b, eps=1e-30):
    """2 a b / (a + b) of non-negative a, b (0 where either is 0, and where a + b <= eps).

    The division is guarded with two `where`s, not by max(a + b, eps): in float32 eps^2
    underflows to 0, and reverse mode through the maximum at a = b = 0 gives 0 / 0 = NaN (the
    bed's and the padded slots' zero strains), which would reach every input of the closure."""
    s = a + b
    some = s > eps
    return jnp.where(some, 2.0 * a * b / jnp.where(some, s, 1.0), 0.0)


def pair_eddy_viscosity(model: str, strain_a, strain_b, z_mid, *, depth, dp, wake=0.0, cs=0.15):
    """nu_t of a pair (Config.sps = "laplacian"): the closure evaluated at the pair's midpoint
    z_mid (|z_mid|, the no-slip wall's mirror being even) with the harmonic mean of the two
    strain rates. Why the harmonic mean: in a log layer |S| = u* / (kappa z), and the harmonic
    mean of 1 / z_a and 1 / z_b is 1 / z_mid exactly, where the arithmetic mean overestimates
    the strain between two rows near the bed (a finite-volume diffusion coefficient's usual
    average for the same reason). Measured on the lattice column: issue 26's note."""
    strain = harmonic_mean(strain_a, strain_b)
    return eddy_viscosity(model, strain, jnp.abs(z_mid), depth=depth, dp=dp, wake=wake, cs=cs)


# cos(y) = sum_k (-1)^k y^2k / (2k)!, k = 0..9: the first omitted term, y^20 / 20!, is below
# 4e-15 for |y| <= pi / 2 (float64's round-off; float32's would need k <= 6)
_COS_TAYLOR = tuple((-1.0) ** k / float(np.prod(np.arange(1, 2 * k + 1))) for k in range(10))


def sin_pi(xi):
    """sin(pi xi) for xi in [0, 1] as a polynomial, cos(pi (xi - 1/2)) to degree 18 (error
    below 4e-15: equal to jnp.sin to round-off in float32 and float64). In a pair loop jnp.sin
    is a call to the C library per pair, about 6 ns a pair on this project's CPU (measured,
    benchmarks/diagnostics/step_terms.py --gathers: a three-sum loop over 2.4 x 10^5 pairs
    0.10 ms, with one jnp.sin 1.5 ms, with this polynomial 0.52 ms)."""
    y = np.pi * (xi - 0.5)
    y2 = y * y
    out = _COS_TAYLOR[-1]
    for c in _COS_TAYLOR[-2::-1]:
        out = out * y2 + c
    return out


def pair_eddy_viscosity_per_pair(model: str, strain_a, strain_b, z_mid, *, depth, dp, wake=0.0,
                                 cs=0.15, eps=1e-30):
    """`pair_eddy_viscosity` rearranged for a pair pass: the same closure (equal to round-off)
    with one division, no square root and no call to the C library's sine per pair (`sin_pi`),
    since in a pass over all pairs each of them costs as much as the rest of the pair's
    arithmetic. For the mixing length,
    l_m^2 = kappa^2 H^2 (1 - xi) xi^2 / (1 + pi Pi xi sin(pi xi))^2 (Eq. 9 squared, its 1 / xi
    taken into the numerator), and with the harmonic mean's 2 S_a S_b / (S_a + S_b) the two
    denominators are one. xi = |z_mid| / H as a product with 1 / H (a scalar)."""
    if model == "mixing-length":
        xi = jnp.abs(z_mid) * (1.0 / depth)
        inside = (xi > 0.0) & (xi < 1.0)
        xi_s = jnp.where(inside, xi, 0.5)
        den = 1.0 + np.pi * wake * xi_s * sin_pi(xi_s)
        num = (KAPPA * depth) ** 2 * (1.0 - xi_s) * xi_s * xi_s * 2.0 * strain_a * strain_b
        # where both strains vanish (the bed's and the padded slots' zeros) nu = 0 and so is its
        # derivative: a denominator of eps would square to 0 in float32 in reverse mode, and
        # the NaN it gives would reach the positions and the depth through z_mid and xi
        s = strain_a + strain_b
        some = inside & (s > eps)
        nu = num / (den * den * jnp.where(some, s, 1.0))
        return jnp.where(some, nu, 0.0)
    elif model == "smagorinsky":
        return (cs * dp) ** 2 * harmonic_mean(strain_a, strain_b, eps)
    elif model == "none":
        return jnp.zeros_like(strain_a * strain_b)
    else:
        raise ValueError(f"unknown turbulence model {model!r}; expected one of {TURBULENCE_MODELS}")
