"""Laminar viscosity of Eq. 17 (the Lo & Shao / Morris form)."""

from __future__ import annotations


def laminar_pair_coefficient(rho_a, rho_b, r2, *, nu, eta2):
    """Coefficient c_ab of the laminar term sum_b m_b c_ab F_ab u_ab, with grad_a W_ab = F_ab r_ab.

    The term is sum_b m_b 4 nu_0 / (rho_a + rho_b) (r_ab . grad_a W_ab) / (|r_ab|^2 + eta^2) u_ab;
    with r_ab . grad_a W_ab = F_ab |r_ab|^2 the coefficient is
    4 nu |r|^2 / ((rho_a + rho_b)(|r|^2 + eta^2)).
    """
    return 4.0 * nu * r2 / ((rho_a + rho_b) * (r2 + eta2))
