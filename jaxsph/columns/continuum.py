"""The continuum column: finite volumes for the steady uniform-flow equation (spec section 9).

    0 = g_x + d/dz[(nu_0 + nu_t) du/dz] - C_d W_d(z) u|u| / (2 d_s),   u(0) = 0,  tau(H) = 0,

nu_t = l_m^2 |du/dz| (Eqs. 8 to 10), (C_s d_p)^2 |du/dz| (Eq. 7) or 0, from the particle solver's
own `eddy_viscosity`; W_d (Eq. 20) with the strip height d_p of the particle solver; the drag is
Eqs. 11 and 12.

Discretisation: n cells with faces z_f = H phi(xi), phi a fixed tanh stretching towards the bed
(static, so the grid scales with the traced depth), unknowns u_i at the cell centres z_i. Cell i
balances, per unit mass-area (the equation above integrated over the cell),

    F_i = g_x dz_i + q_{i+1/2} - q_{i-1/2} - C_d W_d(z_i) u_i |u_i| dz_i / (2 d_s) = 0,
    q_f = (nu_0 + nu_t(z_f, |g_f|)) g_f,   g_f = (u_{i+1} - u_i) / (z_{i+1} - z_i),

with the eddy viscosity evaluated at the faces, g_0 = u_1 / z_1 at the bed (u(0) = 0) and
q = 0 at z = H. The face fluxes are then exact: q_f = g_x (H - z_f) minus the drag above z_f. The
Jacobian of the F_i w.r.t. the u_i is tridiagonal. The solver works with the face gradients g_f
as unknowns and the stress balances E_f = -sum_(i >= f) F_i as equations (float32 accuracy, see
`residual`), whose Jacobian is that tridiagonal one up to two triangular factors. Second order in
1 / n (`tests/test_columns.py` fits the order).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxsph.columns import common
from jaxsph.columns.common import ColumnConfig, ColumnProfile
from jaxsph.state import Params

TRACES = {"count": 0}  # incremented each time `compiled` is traced (recompile checks)


def grid(params: Params, cfg: ColumnConfig):
    """Faces [n + 1], centres [n] and cell widths [n] [m] of the stretched grid."""
    dtype = jnp.result_type(params.depth)
    faces = params.depth * jnp.asarray(common.stretched_faces(cfg.n_cells, cfg.stretch), dtype)
    return faces, 0.5 * (faces[1:] + faces[:-1]), jnp.diff(faces)


def face_gradients(u, zc):
    """g_f at faces 0..n-1 (the bed face from u(0) = 0); the top face carries no stress."""
    return jnp.concatenate([u[:1] / zc[:1], jnp.diff(u) / jnp.diff(zc)])


def centre_spacing(zc):
    """dc_f = z_f+ - z_f-, the distance across face f = 0..n-1 (z = 0 below the bed face)."""
    return jnp.concatenate([zc[:1], jnp.diff(zc)])


def velocities(g, zc):
    """u_i = sum_{f <= i} g_f dc_f: the centre velocities from the face gradients (u(0) = 0)."""
    return jnp.cumsum(g * centre_spacing(zc))


def residual(g, params: Params, cfg: ColumnConfig, dp, coef):
    """Scaled stress balances E_f / (|g_x| H) at the faces f = 0..n-1, given the face gradients g.

    E_f = q_f - sum_(i >= f) (g_x - k_i u_i |u_i|) dz_i is minus the sum of the cell
    balances F_i above face f (module docstring): the same roots, but each E_f is computed to
    round-off in float32 while the F_i of 400 cells would add up their round-off.
    coef [n] is k = C_d W_d / (2 d_s) at the centres (`common.drag_coefficient`).

    **Why the face gradients are the unknowns:** with the velocities as unknowns, g_f = du / dc
    loses |u| / |du| of float32's precision to cancellation (about 1e-4 of the residual); with
    g_f as unknowns the fluxes are exact and u = sum g dc is only summed.
    """
    faces, zc, dz = grid(params, cfg)
    u = velocities(g, zc)
    nu_t = common.eddy_viscosity(cfg, params, g, faces[:-1], dp)
    load = (common.gravity_x(params) + common.drag(u, coef)) * dz
    above = jnp.cumsum(load[::-1])[::-1]
    return ((params.nu + nu_t) * g - above) / common.residual_scale(params)


def gradient_space_linear(dc) -> common.Linear:
    """Linear algebra of the Jacobian J of `residual` w.r.t. the face gradients g, and of J^T.

    J = S M D^-1 with S the sum over the cells above a face, (S F)_f = sum_(i >= f) F_i, D the
    difference operator (D v)_f = (v_f - v_(f-1)) / dc_f (g = D u), and M = S^-1 J D the
    Jacobian of the cell balances w.r.t. the velocities, which is tridiagonal. So
    J x = b <=> x = D M^-1 S^-1 b, and J^T x = b <=> x = S^-T M^-T D^T b with M^T = D^T J^T S^-T
    (the transposed one for reverse mode: the bands of M^T are those of M transposed).
    """
    n, dtype = dc.shape[0], dc.dtype

    def d_op(v):  # D v
        return jnp.concatenate([v[:1], jnp.diff(v)]) / dc

    def d_op_t(v):  # D^T v
        w = v / dc
        return w - jnp.concatenate([w[1:], jnp.zeros(1, w.dtype)])

    def s_inv(v):  # S^-1 v
        return v - jnp.concatenate([v[1:], jnp.zeros(1, v.dtype)])

    def s_inv_t(v):  # S^-T v
        return v - jnp.concatenate([jnp.zeros(1, v.dtype), v[:-1]])

    return common.Linear(
        assemble=lambda mv: common.tridiagonal_bands(lambda v: s_inv(mv(d_op(v))), n, dtype),
        solve=lambda bands, b: d_op(common.tridiagonal_solve(bands, s_inv(b))),
        transpose=common.tridiagonal_transpose,  # the bands of (S^-1 J D)^T
        solve_t=lambda bands, b: s_inv_t(common.tridiagonal_solve(bands, d_op_t(b))),
    )


def continuum_column(params: Params, cfg: ColumnConfig) -> ColumnProfile:
    """Steady continuum column for one parameter set (vmap it for a batch); compiled.

    Args:
      params: scalar `Params` (length, mass and body_force[1] are not used).
      cfg: static `ColumnConfig` (cfg.model is not consulted).

    Returns:
      `ColumnProfile` at the n cell centres, differentiable w.r.t. params by implicit
      differentiation of the steady state.
    """
    static, dp, drag_on = common.split_static(cfg.replace(model="continuum"),
                                              jnp.result_type(params.depth))
    return compiled(params, dp, drag_on, static)


@functools.partial(jax.jit, static_argnames="cfg")
def compiled(params: Params, dp, drag_on, cfg: ColumnConfig) -> ColumnProfile:
    """`continuum_column` with d_p and the drag switch traced (`common.split_static`)."""
    TRACES["count"] += 1
    dtype = jnp.result_type(params.depth)
    faces, zc, dz = grid(params, cfg)
    tol = cfg.tolerance(dtype)
    coef = common.drag_coefficient(zc, params, cfg, dp, points=1)[0] * drag_on
    g0 = face_gradients(common.initial_guess(zc, params, cfg, dp), zc)
    g, res, iters = common.newton_root(
        lambda v: residual(v, params, cfg, dp, coef), g0, gradient_space_linear,
        (centre_spacing(zc),),
        tol=tol, max_iter=cfg.max_iter,
    )
    u = velocities(g, zc)
    g = jnp.concatenate([g, jnp.zeros(1, dtype)])
    dudz = 0.5 * (g[1:] + g[:-1])  # centres are the face midpoints
    tau = common.eddy_viscosity(cfg, params, dudz, zc, dp) * dudz
    return ColumnProfile(
        z=zc, u=u, mask=jnp.ones(zc.shape, bool), weight=dz / params.depth, dudz=dudz, tau=tau,
        depth=params.depth, residual=res, converged=jnp.isfinite(res) & (res <= tol),
        iterations=iters,
    )
