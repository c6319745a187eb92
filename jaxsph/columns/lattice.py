"""The SPH lattice column: the particle solver's own sums on a frozen lattice of a uniform flow.

The particles sit as `scenes.channel` lays them out (over the dummy wall; the no-slip wall's
rows are half a row lower, below): fluid rows z_k = k dz, k = 1..n, n = round(H / d_p) (halves
up, `state.row_count`), dz = H / n; columns x_i = (i + 1/2) dx, dx = L / round(L / d_p) with L = 4 H
(the channel's default length); three bed rows at z = 0, -dz, -2dz with u = 0; density rho_0
everywhere, so V = dx dz and the pressure term vanishes. With u = u(z) the x sums of Eq. 17
collapse into row-pair weights, for a row offset o (z_a - z_b = o dz) and F the kernel's gradient
factor (grad_a W_ab = F r_ab, h = 1.2 d_p, periodic columns):

    A_o = V sum_i F(r_io),   B_o = V sum_i F(r_io) r_io^2 / (r_io^2 + eta^2),
    r_io = |(i dx, o dz)|,

and the fluid rows' equations, signs exactly as in `physics/rates.py`, read

    G_a   = sum_o A_o (o dz) (u_(a-o) - u_a)                      velocity gradient du/dz (sec. 3)
    tau_a = nu_t(z_a, |G_a|) G_a                                  SPS shear stress / rho (Eq. 4)
    0     = g_x + sum_o A_o (o dz) (tau_a + tau_(a-o))             SPS term of Eq. 17
              + sum_o 2 nu_0 B_o (u_a - u_(a-o))                  laminar term of Eq. 17
              - C_d W_d(z_a) u_a |u_a| / (2 d_s)                  drag (Eqs. 11, 12, 20),

where the sums run over the rows that exist (bed rows carry tau = 0, the spec's **Choice**).
The top rows keep the free surface's kernel deficiency, as the 2D solver does. The lattice's
own moments are not those of the continuum: sum_b V (-F) (z_a - z_b)^2 = 0.991 and its laminar
analogue 0.981 at h / d_p = 1.2 (`lattice_moments`), whatever d_p, so the lattice column tends to
a continuum column with those factors on du/dz and nu_0, not to the exact one.

The near-bed discretisation follows the 2D scheme's (`ColumnConfig.wall`, `sps`, `drag_points`,
as `jaxsph.Config`'s):

- wall "noslip": the rows sit at z_k = (k - 1/2) dz and the bed rows at -(i - 1/2) dz, each bed
  row taking the fluid's Shepard average reversed, u_w = -sum_k W_ik u_k / sum_k W_ik (the
  no-slip wall of Adami et al. 2012; `bed_kernel_weights`), and the fluid's strain rate and
  stress unreversed; the surface mirror sits at z = D. So the water fills (0, D] with its
  no-slip plane at z = 0, as the continuum's does, where over the dummy wall (u = 0 on the bed
  rows, z = 0 the no-slip plane) it fills (dz/2, D + dz/2]: a flow half a row deeper than its
  weight, which made the 4 mm lattice 4 to 8 % faster than a continuum of that geometry solved
  on it (issue 26's note);
- sps "laplacian": the SPS term in Morris's form, sum_o 2 nu_t,a,a-o B_o (u_a - u_(a-o)) with
  the pair's eddy viscosity at its midpoint from the harmonic mean of the rows' strain rates
  (`turbulence.pair_eddy_viscosity`), the laminar term beside it, both over the Laplacian's
  lattice moment -sum_o B_o (o dz)^2, so that a quadratic profile is exact;
- drag_points 2: each row's drag as the sum over its strip's two halves, each with its own W_d
  and the row's u + s G at the half's centre s = -+ d_p / 4 (`common.strip_drag`).

The rows are padded to the static count `cfg.rows`; the depth (and d_p) are traced, so only the
mask and the positions change with them and a batch of depths vmaps without recompiling. The
derivative w.r.t. H is that at fixed n: n = round(H / d_p) jumps where H / d_p crosses a
half-integer, and the profile with it. The unknowns are the
row increments w_k = u_k - u_(k-1) (exact differences in float32); padded rows solve w = 0, so
they repeat the top row. The dense Jacobian (rows <= ~100) is assembled by forward mode.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import kernels
from jaxsph.columns import common
from jaxsph.columns.common import ColumnConfig, ColumnProfile
from jaxsph.scenes import BED_ROWS
from jaxsph.state import Params, row_count

LENGTH_FACTOR = 4.0  # L / H of `scenes.channel`'s default domain
ROW_REACH = 3  # row offsets summed; 2h = 2.4 d_p < 3 dz whenever n >= 3
COLUMN_REACH = 4  # column offsets summed; 2h < 4 dx for any L / d_p >= 3
TRACES = {"count": 0}  # incremented each time `compiled` is traced (recompile checks)


def lattice_spacing(params: Params, dp):
    """(n, dz, dx): fluid rows (traced integer, as a float), row and column spacing [m]."""
    n = row_count(params.depth, dp)
    length = LENGTH_FACTOR * params.depth
    nx = jnp.maximum(jnp.round(length / dp), 1.0)
    return n, params.depth / n, length / nx


def row_weights(dx, dz, dp, cfg: ColumnConfig):
    """A_o and B_o for o = -ROW_REACH..ROW_REACH (module docstring), [2 ROW_REACH + 1] each."""
    h = cfg.h_factor * dp
    i = np.arange(-COLUMN_REACH, COLUMN_REACH + 1)[None, :]
    o = np.arange(-ROW_REACH, ROW_REACH + 1)[:, None]
    self_pair = (i == 0) & (o == 0)
    r2 = (i * dx) ** 2 + (o * dz) ** 2
    r = jnp.sqrt(jnp.where(self_pair, h * h, r2))  # guarded: the self pair sits at r = 0
    f = jnp.where(self_pair, 0.0, kernels.grad_factor(r, h))
    vol = dx * dz
    eta2 = cfg.eta2_factor * h * h
    return vol * jnp.sum(f, 1), vol * jnp.sum(f * r2 / (r2 + eta2), 1)


def lattice_moments(cfg: ColumnConfig, dtype=None):
    """(M1, M2) = -sum_o A_o (o dz)^2 and -sum_o B_o (o dz)^2 on the square lattice dx = dz = d_p.

    M1 is what the SPH gradient gives for du/dz = 1 (1 in the continuum), M2 the factor on the
    laminar viscosity; both depend on h / d_p only.
    """
    dp = jnp.asarray(cfg.dp, dtype or jnp.zeros(()).dtype)
    a, b = row_weights(dp, dp, dp, cfg)
    o2 = (np.arange(-ROW_REACH, ROW_REACH + 1) * cfg.dp) ** 2
    return -jnp.sum(a * o2), -jnp.sum(b * o2)


def _shifted(ext, o, m):
    """Rows a - o of the extended row array, for the m rows a = 1..m."""
    start = ROW_REACH + BED_ROWS - o
    return jax.lax.slice_in_dim(ext, start, start + m)


def _extend(fluid, n, bed, top_parity=None):
    """The row array extended by ROW_REACH rows below the BED_ROWS bed rows and above the m
    fluid rows, and which extended rows exist (real, bed or mirror rows, as 0/1).

    bed: the bed rows' values [BED_ROWS], bed row 1 (next to the fluid) first. top_parity None:
    no rows above the top real row n (traced; the k17 scheme's deficient surface); else the
    ROW_REACH rows above it are the mirror images of rows n, n - 1, ... about the surface,
    times top_parity (the surface ghosts of the consistent scheme)."""
    m = fluid.shape[0]
    dtype = fluid.dtype
    k = jnp.arange(m + 2 * ROW_REACH + BED_ROWS) - (ROW_REACH + BED_ROWS) + 1
    kf = k.astype(dtype)
    real = (k >= 1) & (kf <= n)
    is_bed = (k <= 0) & (k > -BED_ROWS)
    if top_parity is None:
        mirror = jnp.zeros_like(real)
    else:
        mirror = (kf > n) & (kf <= n + ROW_REACH) & (2 * n + 1 - kf >= 1)
    src = jnp.clip(jnp.where(real, k - 1, (2 * n - kf).astype(k.dtype)), 0, m - 1)
    bed_rows = jnp.asarray(bed, dtype)[jnp.clip(-k, 0, BED_ROWS - 1)]
    ext = jnp.where(real, fluid[src], jnp.where(mirror, (top_parity or 0.0) * fluid[src],
                                                jnp.where(is_bed, bed_rows, 0.0)))
    return ext.astype(dtype), (real | mirror | is_bed).astype(dtype)


def bed_kernel_weights(dx, dz, dp, cfg: ColumnConfig):
    """w[i, k]: the kernel weight of fluid row k (k = 1..ROW_REACH) on bed row i (i = 1..BED_ROWS)
    of the no-slip wall, summed over the columns: the lattice form of the Shepard average
    sum_f W_wf phi_f / sum_f W_wf by which each bed particle takes the fluid's velocity and
    strain rate (`physics.rates`, Config.wall = "noslip"); bed row i at -(i - 1/2) dz, fluid
    row k at (k - 1/2) dz, so the pair spans k + i - 1 rows. Rows out of reach weigh 0."""
    h = cfg.h_factor * dp
    cols = np.arange(-COLUMN_REACH, COLUMN_REACH + 1)
    offset = (np.arange(1, ROW_REACH + 1)[None, :] + np.arange(1, BED_ROWS + 1)[:, None] - 1)
    r = jnp.sqrt((cols[None, None, :] * dx) ** 2 + (offset[:, :, None] * dz) ** 2)
    return jnp.sum(kernels.w(r, h), -1)


def _bed_from_fluid(fluid, weights):
    """[BED_ROWS] Shepard averages of the first ROW_REACH fluid rows (0 where none reaches)."""
    num = weights @ fluid[:ROW_REACH]
    den = jnp.sum(weights, -1)
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)


def row_heights(n_rows: int, dz, cfg: ColumnConfig, dtype):
    """z of the first n_rows lattice rows: k dz over the dummy wall (whose top bed row, at z = 0,
    is the no-slip plane), (k - 1/2) dz over the no-slip wall (the plane z = 0 midway between the
    first fluid and the first bed row, `scenes.channel`)."""
    k = jnp.arange(1, n_rows + 1, dtype=dtype)
    return (k - (0.5 if cfg.noslip else 0.0)) * dz


def row_terms(u, params: Params, cfg: ColumnConfig, dp, coef=None):
    """(z, exists, G, tau, acceleration) of the m rows for velocities u [m] (module docstring).

    coef [P, m] is k = C_d W_d / (2 d_s) at the drag's P quadrature points of each row
    (`common.drag_coefficient`), None: computed.
    """
    m = u.shape[0]
    dtype = u.dtype
    n, dz, dx = lattice_spacing(params, dp)
    z = row_heights(m, dz, cfg, dtype)
    exists = jnp.arange(1, m + 1) <= n
    a_o, b_o = row_weights(dx, dz, dp, cfg)
    top = 1.0 if cfg.scheme == "consistent" else None  # the surface ghosts' rows
    wall = bed_kernel_weights(dx, dz, dp, cfg) if cfg.noslip else None
    zero_bed = jnp.zeros(BED_ROWS, dtype)

    def extend(values, top_parity, bed_parity):
        """values extended: bed rows zero (dummy wall) or bed_parity times the fluid's Shepard
        average (no-slip wall), the top mirrored with top_parity (consistent scheme)."""
        bed = zero_bed if wall is None else bed_parity * _bed_from_fluid(values, wall)
        return _extend(values, n, bed, None if top is None else top_parity)

    u_ext, e_ext = extend(u, 1.0, -1.0)
    offsets = [o for o in range(-ROW_REACH, ROW_REACH + 1) if o != 0]
    grad = sum(a_o[o + ROW_REACH] * (o * dz) * (_shifted(u_ext, o, m) - u)
               * _shifted(e_ext, o, m) for o in offsets)
    if top is not None:  # the corrected gradient: every row's support is complete, L = 1 / M_zz
        grad = grad / -sum(a_o[o + ROW_REACH] * (o * dz) ** 2 for o in offsets)
    nu_t = jnp.where(exists, common.eddy_viscosity(cfg, params, grad, z, dp), 0.0)
    tau = nu_t * grad
    diffusion = [b_o[o + ROW_REACH] * (u - _shifted(u_ext, o, m)) * _shifted(e_ext, o, m)
                 for o in offsets]
    if cfg.sps == "laplacian":
        # Morris's form with the pair's eddy viscosity at its midpoint, the strain rates'
        # harmonic mean (exact at the midpoint of a log-law profile), and the Laplacian's
        # lattice moment taken out (`physics.rates`, Config.sps)
        g_ext, _ = extend(jnp.abs(grad), 1.0, 1.0)
        nu_pair = [common.pair_eddy_viscosity(cfg, params, jnp.abs(grad),
                                              _shifted(g_ext, o, m), z - 0.5 * o * dz, dp)
                   for o in offsets]
        norm = -sum(b_o[o + ROW_REACH] * (o * dz) ** 2 for o in offsets)
        sps = sum(2.0 * nu * d for nu, d in zip(nu_pair, diffusion, strict=True)) / norm
        lam = sum(2.0 * params.nu * d for d in diffusion) / norm
    else:
        # the spec's SPS term, the kernel divergence of tau: the mirror rows carry it reversed,
        # dummy bed rows none (the spec's Choice), no-slip bed rows the fluid's (even)
        t_ext, _ = extend(tau, -1.0, 1.0)
        sps = sum(a_o[o + ROW_REACH] * (o * dz) * (tau + _shifted(t_ext, o, m))
                  * _shifted(e_ext, o, m) for o in offsets)
        lam = sum(2.0 * params.nu * d for d in diffusion)
    if coef is None:
        coef = common.drag_coefficient(z, params, cfg, dp)
    acc = common.gravity_x(params) + sps + lam + common.strip_drag(u, grad, coef, cfg, dp)
    return z, exists, grad, tau, acc


def residual(w, params: Params, cfg: ColumnConfig, dp, coef):
    """Scaled row balances acc_a dz / (|g_x| H) of the rows that exist, w_a on padded rows."""
    u = jnp.cumsum(w)
    _, exists, _, _, acc = row_terms(u, params, cfg, dp, coef)
    _, dz, _ = lattice_spacing(params, dp)
    return jnp.where(exists, acc * dz / common.residual_scale(params), w)


def lattice_column(params: Params, cfg: ColumnConfig) -> ColumnProfile:
    """Steady SPH lattice column for one parameter set (vmap it for a batch); compiled.

    Args:
      params: scalar `Params` (length, mass and body_force[1] are not used).
      cfg: static `ColumnConfig` (cfg.model is not consulted); cfg.rows rows are held.

    Returns:
      `ColumnProfile` at the cfg.rows lattice rows, mask marking the n = round(H / d_p) real ones;
      if n > cfg.rows the column is truncated and flagged (residual inf, converged False).
    """
    static, dp, drag_on = common.split_static(cfg.replace(model="lattice"),
                                              jnp.result_type(params.depth))
    return compiled(params, dp, drag_on, static)


@functools.partial(jax.jit, static_argnames="cfg")
def compiled(params: Params, dp, drag_on, cfg: ColumnConfig) -> ColumnProfile:
    """`lattice_column` with d_p and the drag switch traced (`common.split_static`)."""
    TRACES["count"] += 1
    dtype = jnp.result_type(params.depth)
    m = cfg.rows
    n, dz, _ = lattice_spacing(params, dp)
    z = row_heights(m, dz, cfg, dtype)
    tol = cfg.tolerance(dtype)
    coef = common.drag_coefficient(z, params, cfg, dp) * drag_on
    u0 = common.initial_guess(z, params, cfg, dp)  # constant above H: padded rows start at w = 0
    w0 = jnp.diff(u0, prepend=jnp.zeros(1, dtype))
    w, res, iters = common.newton_root(
        lambda v: residual(v, params, cfg, dp, coef), w0,
        functools.partial(common.dense_linear, m, jnp.dtype(dtype)),
        tol=tol, max_iter=cfg.max_iter,
    )
    u = jnp.cumsum(w)
    z, exists, grad, tau, _ = row_terms(u, params, cfg, dp, coef)
    fits = n <= m
    res = jnp.where(fits, res, jnp.inf)
    return ColumnProfile(
        z=z, u=u, mask=exists, weight=jnp.where(exists, 1.0 / n, 0.0), dudz=grad, tau=tau,
        depth=params.depth, residual=res, converged=fits & jnp.isfinite(res) & (res <= tol),
        iterations=iters,
    )
