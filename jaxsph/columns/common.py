"""What both column models share: the static config, the profile, the Newton solver, helpers.

Both models solve the steady, streamwise-averaged uniform-flow equation (spec section 9)

    0 = g_x + d/dz[(nu_0 + nu_t) du/dz] - C_d W_d(z) u|u| / (2 d_s),   u(0) = 0,  tau(H) = 0,

with nu_t from `physics.turbulence.eddy_viscosity` (Eqs. 7 to 10, |S| = |du/dz|) and W_d from
`physics.roughness.shape_function` (Eq. 20). The discrete residual r(u; params) = 0 is solved by a
damped Newton method and differentiated implicitly (`newton_root`): the cotangent of the
parameters is -(dr/dparams)^T (dr/du)^-T u_bar at the root, so the iterations are never
differentiated.

Residual scaling (what `ColumnProfile.residual` reports): each equation is an out-of-balance force
per unit bed area divided by the column's weight along the slope, |g_x| H, so 1e-6 means a
millionth of the driving force is unbalanced. Lattice: the force on the worst row,
acc_a dz / (|g_x| H). Continuum: the force on the worst water column above a face (the sum of the
cell balances above it), i.e. the shear-stress imbalance at that face relative to the bed stress.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.physics import roughness, turbulence
from jaxsph.state import Params, near_bed_options

MODELS = ("continuum", "lattice")
DEFAULT_TOL = {4: 3e-5, 8: 1e-12}  # residual tolerance by float size (bytes), when cfg.tol is None
DRAG_EPS = 1e-12  # the |u| guard of roughness.drag_acceleration


@dataclasses.dataclass(frozen=True)
class ColumnConfig:
    """Static configuration of a column solve (hashable: a static jit argument).

    Attributes:
      model: "continuum" (finite volumes) or "lattice" (the particle solver's SPH sums, frozen).
      dp: particle spacing d_p [m]: strip height of W_d (Eq. 20) and Smagorinsky Delta (Eq. 7);
        for the lattice also the row spacing and h = h_factor d_p.
      turbulence: "mixing-length", "smagorinsky" or "none".
      drag: whether the roughness drag zone is on.
      n_cells: continuum cells over the depth.
      stretch: continuum grid clustering towards the bed, z_f = H (1 - tanh(a (1 - xi)) / tanh(a));
        0 gives a uniform grid. The default puts the first face at about 0.03 H / n_cells, which
        resolves the viscous layer at z = 0.
      max_rows: lattice rows held (padded), None: round(max_depth / dp).
      max_depth: deepest flow the padded lattice must hold when max_rows is None [m].
      tol: residual tolerance (see module docstring); None: 3e-5 in float32, 1e-12 in float64.
      max_iter: cap on Newton iterations.
      h_factor: h / d_p of the lattice kernel (the particle solver's Config.h_factor).
      eta2_factor: eta^2 / h^2 of the lattice's laminar term (Config.eta2_factor).
      scheme: the 2D scheme whose sums the lattice column reproduces (Config.scheme): "k17"
        (the top rows keep the free surface's kernel deficiency) or "consistent" (mirror rows
        above the surface z_s, velocity even and shear stress odd, as the surface ghosts; and
        the corrected velocity gradient). The continuum column ignores it.
      wall, sps, drag_points: the near-bed discretisation, as the 2D scheme's (`Config`; None:
        the scheme's default). The continuum column ignores them.
    """

    model: str = "continuum"
    dp: float = 0.002
    turbulence: str = "mixing-length"
    drag: bool = True
    n_cells: int = 400
    stretch: float = 3.0
    max_rows: int | None = None
    max_depth: float = 0.1
    tol: float | None = None
    max_iter: int = 60
    h_factor: float = 1.2
    eta2_factor: float = 0.01
    scheme: str = "k17"
    wall: str | None = None
    sps: str | None = None
    drag_points: int | None = None

    def __post_init__(self):
        # the near-bed discretisation of the lattice: the 2D scheme's (`jaxsph.state.Config`)
        for name, value in near_bed_options(self.scheme, wall=self.wall, sps=self.sps,
                                            drag_points=self.drag_points).items():
            object.__setattr__(self, name, value)
        if self.scheme not in ("k17", "consistent"):
            raise ValueError(f"unknown scheme {self.scheme!r}; expected 'k17' or 'consistent'")
        if self.model not in MODELS:
            raise ValueError(f"unknown column model {self.model!r}; expected one of {MODELS}")
        turbulence.check_turbulence_model(self.turbulence)
        if not self.dp > 0:
            raise ValueError(f"d_p = {self.dp} m must be positive (e.g. dp=0.002)")
        if self.n_cells < 4:
            raise ValueError(f"n_cells = {self.n_cells} is too few; use at least 4 (default 400)")
        if self.stretch < 0:
            raise ValueError(f"stretch = {self.stretch} must be >= 0 (0: uniform grid)")
        if self.max_rows is not None and self.max_rows < 1:
            raise ValueError(f"max_rows = {self.max_rows} must be positive or None")
        if self.max_iter < 1:
            raise ValueError(f"max_iter = {self.max_iter} must be positive")

    @property
    def noslip(self) -> bool:
        return self.wall == "noslip"

    @property
    def rows(self) -> int:
        """Padded lattice row count."""
        if self.max_rows is not None:
            return int(self.max_rows)
        return max(int(round(self.max_depth / self.dp)), 1)

    @property
    def h(self) -> float:
        return self.h_factor * self.dp

    def tolerance(self, dtype) -> float:
        if self.tol is not None:
            return float(self.tol)
        return DEFAULT_TOL[jnp.dtype(dtype).itemsize]

    def replace(self, **changes) -> ColumnConfig:
        return dataclasses.replace(self, **changes)


class ColumnProfile(NamedTuple):
    """A steady column profile ([M] arrays; a leading batch axis when vmapped).

    Attributes:
      z: elevations above the numerical bed [M] [m]: cell centres (continuum) or lattice rows
        (padded rows continue the lattice above H).
      u: steady streamwise velocity [M] [m/s]; padded rows repeat the top row.
      mask: [M] bool, the real entries.
      weight: [M] quadrature weights of the depth average (zero on padding; they sum to 1).
      dudz: du/dz [M] [1/s]: the model's own gradient (face average, or the SPH sum).
      tau: turbulent shear stress tau_xz / rho = nu_t du/dz [M] [m^2/s^2].
      depth: H [m].
      residual: max abs scaled residual at the solution (see module docstring); inf if the
        lattice's max_rows cannot hold the depth.
      converged: residual <= tolerance (and the lattice holds the depth).
      iterations: Newton iterations taken.
    """

    z: jax.Array
    u: jax.Array
    mask: jax.Array
    weight: jax.Array
    dudz: jax.Array
    tau: jax.Array
    depth: jax.Array
    residual: jax.Array
    converged: jax.Array
    iterations: jax.Array


def split_static(cfg: ColumnConfig, dtype):
    """(the config that is compiled, d_p and the drag switch as traced values of `dtype`).

    Neither d_p nor the drag switch fixes a shape (the lattice holds cfg.rows rows whatever d_p),
    so they travel as values (drag off multiplies k = C_d W_d / (2 d_s) by 0), and the compiled
    config carries placeholders for them and for what the model does not read: configurations
    that differ only there share one compilation (a d_p sweep does not recompile).
    """
    keep = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    if cfg.model == "lattice":
        keep.update(max_rows=cfg.rows, n_cells=ColumnConfig.n_cells, stretch=ColumnConfig.stretch)
    else:
        keep.update(max_rows=None, h_factor=ColumnConfig.h_factor,
                    eta2_factor=ColumnConfig.eta2_factor)
    keep.update(dp=ColumnConfig.dp, max_depth=ColumnConfig.max_depth, drag=True)
    return ColumnConfig(**keep), jnp.asarray(cfg.dp, dtype), jnp.asarray(float(cfg.drag), dtype)


def gravity_x(params: Params):
    """g_x = g sin(arctan S0) + body_force[0] [m/s^2]."""
    return params.gravity[..., 0]


def residual_scale(params: Params):
    """|g_x| H, the column's weight along the slope per unit mass-area; guarded away from zero."""
    tiny = jnp.finfo(jnp.result_type(params.depth)).tiny
    return jnp.maximum(jnp.abs(gravity_x(params)) * params.depth, 1e3 * tiny)


def stretched_faces(n: int, stretch: float) -> np.ndarray:
    """Static face positions xi_f in [0, 1], clustered towards xi = 0 (host numpy, [n + 1])."""
    xi = np.linspace(0.0, 1.0, n + 1)
    if stretch == 0:
        return xi
    phi = 1.0 - np.tanh(stretch * (1.0 - xi)) / np.tanh(stretch)
    phi[0], phi[-1] = 0.0, 1.0
    return phi


def eddy_viscosity(cfg: ColumnConfig, params: Params, dudz, z, dp):
    """nu_t at elevations z, from the particle solver's closure with |S| = |du/dz|."""
    strain = turbulence.strain_rate_magnitude(0.0, dudz, 0.0, 0.0)
    return turbulence.eddy_viscosity(
        cfg.turbulence, strain, z, depth=params.depth, dp=dp, wake=params.wake, cs=params.cs
    )


def drag_coefficient(z, params: Params, cfg: ColumnConfig, dp, points: int | None = None):
    """k_j(z) = C_d W_d,j(z) / (2 d_s) [1/m] at the drag's quadrature points j of each strip
    (Eqs. 11, 12, 20; `roughness.strip_points`), [P, ...] for P = points (default
    cfg.drag_points), zero with the drag off.

    W_d does not depend on u, so a solve evaluates it once, before the Newton loop, which keeps
    the shape function's closed form out of the loop's residual and Jacobian.
    """
    points = cfg.drag_points if points is None else points
    if not cfg.drag:
        return jnp.zeros((points,) + z.shape, z.dtype)
    ds = params.sphere_diameter
    w = roughness.strip_shape_functions(z, params.rd, ds, dp, points)
    return params.cd * w / (2.0 * ds)


def drag(u, coef):
    """-k u |u| [m/s^2]: `roughness.drag_acceleration` for a velocity (u, 0), same |u| guard."""
    return -coef * jnp.sqrt(u * u + DRAG_EPS * DRAG_EPS) * u


def strip_drag(u, dudz, coef, cfg: ColumnConfig, dp):
    """The drag of each row's strip: sum_j -k_j u_j |u_j| with u_j = u + (du/dz) s_j at the
    quadrature points s_j of the strip (`roughness.strip_points`; one point: the row's own u)."""
    offsets = roughness.strip_points(coef.shape[0])
    return sum(drag(u + dudz * (s * dp), c) for s, c in zip(offsets, coef, strict=True))


def pair_eddy_viscosity(cfg: ColumnConfig, params: Params, strain_a, strain_b, z_mid, dp):
    """nu_t of a pair of rows (Config.sps = "laplacian"): the closure at the pair's midpoint
    with the harmonic mean of the two strain rates (`turbulence.pair_eddy_viscosity`)."""
    return turbulence.pair_eddy_viscosity(cfg.turbulence, strain_a, strain_b, z_mid,
                                          depth=params.depth, dp=dp, wake=params.wake,
                                          cs=params.cs)


def initial_guess(z, params: Params, cfg: ColumnConfig, dp):
    """The drag-free profile: (nu + c(z) |u'|) u' = g_x (H - z), integrated from u(0) = 0.

    nu_t = c(z) |du/dz| for every model, so this local stress balance has the closed form
    u' = 2 tau / (nu + sqrt(nu^2 + 4 c tau)); it is the exact continuum solution without drag and
    lies above the solution with it (Newton takes 4 to 10 steps from it for the flume tests).
    Integrated by the trapezoidal rule on a fine stretched grid and interpolated to z.
    """
    zf = params.depth * jnp.asarray(stretched_faces(512, 4.0), z.dtype)
    gx = gravity_x(params)
    tau = jnp.abs(gx) * (params.depth - zf)
    c = eddy_viscosity(cfg, params, jnp.ones_like(zf), zf, dp) / turbulence.strain_rate_magnitude(
        0.0, 1.0, 0.0, 0.0
    )
    dudz = 2.0 * tau / (params.nu + jnp.sqrt(params.nu**2 + 4.0 * c * tau))
    uf = jnp.concatenate([jnp.zeros(1, z.dtype), jnp.cumsum(0.5 * (dudz[1:] + dudz[:-1])
                                                             * jnp.diff(zf))])
    return jnp.sign(gx) * jnp.interp(z, zf, uf)


# --- the Jacobian's linear algebra, assembled from matvecs: Newton and its derivative share it ---


class Linear(NamedTuple):
    """How to assemble and solve a model's Jacobian J (and J^T) from matvecs.

    assemble(matvec) -> A and solve(A, b) -> J^-1 b; transpose(A) -> A_t and
    solve_t(A_t, b) -> J^-T b. A may be any array (bands of a tridiagonal factor, a dense matrix).
    """

    assemble: Callable
    solve: Callable
    transpose: Callable
    solve_t: Callable


def tridiagonal_bands(matvec, n: int, dtype):
    """(dl, d, du) [3, n] of a tridiagonal A known only through x -> A x (three probe products)."""
    idx = np.arange(n)
    probes = jnp.asarray(idx[None, :] % 3 == np.arange(3)[:, None], dtype)
    cols = jax.vmap(matvec)(probes)  # cols[c, i] = sum_j A_ij [j % 3 == c]
    d = cols[idx % 3, idx]
    dl = jnp.where(idx > 0, cols[(idx - 1) % 3, idx], 0.0)
    du = jnp.where(idx < n - 1, cols[(idx + 1) % 3, idx], 0.0)
    return jnp.stack([dl, d, du])


def tridiagonal_transpose(bands):
    """The bands (dl, d, du) of A^T from those of A."""
    dl, d, du = bands
    zero = jnp.zeros(1, d.dtype)
    return jnp.stack([jnp.concatenate([zero, du[:-1]]), d, jnp.concatenate([dl[1:], zero])])


def tridiagonal_solve(bands, b):
    return jax.lax.linalg.tridiagonal_solve(bands[0], bands[1], bands[2], b[:, None])[:, 0]


def dense_linear(n: int, dtype) -> Linear:
    """Dense J assembled column by column (for systems of up to a few hundred unknowns)."""

    def assemble(matvec):
        return jax.vmap(matvec)(jnp.eye(n, dtype=dtype)).T

    return Linear(assemble, jnp.linalg.solve, jnp.transpose, jnp.linalg.solve)


def newton_root(residual, u0, make_linear: Callable, linear_args=(), *, tol, max_iter):
    """Root of residual(u) = 0 by damped Newton, differentiable by the implicit function theorem.

    Each iteration evaluates the residual and its Jacobian once, at the trial point
    u - alpha J^-1 r: the trial is taken if it lowers |r|^2 by the Armijo factor (and alpha
    doubles again, up to 1), else alpha halves. It stops at max |r| <= tol, at max_iter, or
    when alpha falls below 2^-12 (the round-off floor). A while_loop with a cap, so it vmaps
    (members that finish early idle).

    The derivative (reverse mode, `jax.custom_vjp`): at the root u*, the cotangent of the
    closed-over values is -(dr/dtheta)^T J^-T u_bar, with the Jacobian J the last iteration
    assembled (J at u* itself) and one vector-Jacobian product of the residual. The iterations
    are never differentiated, and J is not assembled again in the derivative (as
    `jax.lax.custom_root` did, from linearisations): the lattice column's value-and-gradient
    program is a fifth smaller and compiles in 8.1 s against 10.3 (this CPU), with the same
    gradients to 1e-13.

    Args:
      residual: u [M] -> r [M], closing over the traced parameters.
      u0: initial guess [M] (the root does not depend on it).
      make_linear: make_linear(*linear_args) -> the Jacobian's `Linear` algebra (a function
        that closes over no traced value, such as a module-level one or a partial of constants).
      linear_args: the traced values the linear algebra needs (they pass no derivative: the
        root does not depend on how J is solved).

    Returns:
      (u, max |r|, iterations); u carries the implicit gradient w.r.t. the closed-over values.
    """
    f, consts = jax.closure_convert(residual, u0)
    linear_args = jax.lax.stop_gradient(tuple(linear_args))
    u, res, iters = _root(f, make_linear, tol, max_iter, u0, linear_args, *consts)
    return u, jax.lax.stop_gradient(res), jax.lax.stop_gradient(iters).astype(jnp.int32)


def _newton(f, x0, linear: Linear, tol, max_iter):
    """The damped Newton iterations of `newton_root`: (root, J there, max |r|, iterations)."""

    def evaluate(x):
        r, lin = jax.linearize(f, x)
        return r, jnp.sum(r * r), linear.assemble(lin)

    def cond(carry):
        _, r, _, _, k, alpha = carry
        going = (k < max_iter) & (jnp.max(jnp.abs(r)) > tol) & (alpha >= 2.0**-12)
        return going | (k < 0)

    def body(carry):
        x, r, m, jac, k, alpha = carry
        trial = jnp.where(k < 0, x, x - alpha * linear.solve(jac, r))
        r_t, m_t, jac_t = evaluate(trial)
        ok = jnp.isfinite(m_t) & (m_t <= (1.0 - 1e-4 * alpha) * m)
        pick = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
        alpha = jnp.where(ok, jnp.minimum(2.0 * alpha, 1.0), 0.5 * alpha)
        return pick(trial, x), pick(r_t, r), pick(m_t, m), pick(jac_t, jac), k + 1, alpha

    # the first pass (k = -1) evaluates x0 itself, which m = inf accepts
    dtype = x0.dtype
    jac0 = jax.eval_shape(evaluate, x0)[2]
    carry = (x0, jnp.zeros_like(x0), jnp.asarray(jnp.inf, dtype), jnp.zeros(jac0.shape, dtype),
             jnp.int32(-1), jnp.asarray(1.0, dtype))
    x, r, _, jac, k, _ = jax.lax.while_loop(cond, body, carry)
    return x, jac, jnp.max(jnp.abs(r)), k


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def _root(f, make_linear, tol, max_iter, u0, linear_args, *consts):
    linear = make_linear(*linear_args)
    x, _, res, k = _newton(lambda u: f(u, *consts), u0, linear, tol, max_iter)
    return x, res, k


def _root_fwd(f, make_linear, tol, max_iter, u0, linear_args, *consts):
    linear = make_linear(*linear_args)
    x, jac, res, k = _newton(lambda u: f(u, *consts), u0, linear, tol, max_iter)
    return (x, res, k), (x, jac, linear_args, consts)


def _root_bwd(f, make_linear, tol, max_iter, saved, cotangents):
    x, jac, linear_args, consts = saved
    linear = make_linear(*linear_args)
    lam = linear.solve_t(linear.transpose(jac), cotangents[0])
    _, vjp = jax.vjp(lambda *c: f(x, *c), *consts)
    return (jnp.zeros_like(x), jax.tree.map(jnp.zeros_like, linear_args), *vjp(-lam))


_root.defvjp(_root_fwd, _root_bwd)


# --- functions of a profile ---


def depth_mean_velocity(prof: ColumnProfile):
    """Depth average of u over [0, H]: cell-width quadrature (continuum), row mean (lattice)."""
    return jnp.sum(prof.weight * prof.u, axis=-1)


def interpolate(prof: ColumnProfile, z_query):
    """u at z_query, linear between entries, u(0) = 0, constant above the top entry.

    Args:
      prof: one profile (vmap this for a batch of profiles).
      z_query: elevations, any shape [m].
    """
    if prof.u.ndim > 1:
        return jax.vmap(lambda p: interpolate(p, z_query))(prof)
    zero = jnp.zeros(1, prof.u.dtype)
    return jnp.interp(jnp.asarray(z_query, prof.u.dtype), jnp.concatenate([zero, prof.z]),
                      jnp.concatenate([zero, prof.u]))
