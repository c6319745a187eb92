"""Equation of state and the pressure term (Eqs. 16 to 18)."""

from __future__ import annotations


def equation_of_state(rho, *, rho0, c0):
    """P = c_0^2 (rho - rho_0) (Eq. 18) [Pa]."""
    return c0 * c0 * (rho - rho0)


def hydrostatic_density(z, *, depth, g_normal, rho0, c0):
    """rho = rho_0 + rho_0 g cos(theta) (H - z) / c_0^2, the initial density of a still column.

    Args:
      z: elevations [m]; depth: H [m]; g_normal: g cos(theta) [m/s^2].
    """
    return rho0 + rho0 * g_normal * (depth - z) / (c0 * c0)


def pressure_pair_coefficient(p_over_rho2_a, p_over_rho2_b):
    """The symmetric factor (P_a / rho_a^2 + P_b / rho_b^2) of the pressure term of Eq. 17.

    The acceleration is -sum_b m_b (P_a/rho_a^2 + P_b/rho_b^2) grad_a W_ab, antisymmetric in a, b,
    so momentum is conserved pairwise.
    """
    return p_over_rho2_a + p_over_rho2_b
