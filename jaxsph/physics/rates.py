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
from jax import lax

from jaxsph import ghosts, kernels
from jaxsph.neighbors import NeighborList, minimum_image, take
from jaxsph.physics import pressure, roughness, turbulence, viscosity
from jaxsph.state import BED, FLUID, Config, Params, State, Tags, buffer_mask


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

    def of(self, a):
        """a_b [K, N] of a per-slot array a [N + G] (`take`)."""
        return take(a, self.j)


class Rates(NamedTuple):
    """Time derivatives and the quantities the time step and diagnostics need."""

    drho: jax.Array  # [N]
    acc: jax.Array  # [N, 2]
    nu_t: jax.Array  # [N] eddy viscosity
    grad_u: jax.Array  # [N, 4]: du/dx, du/dz, dw/dx, dw/dz
    tau: jax.Array  # [N, 3] SPS stress / rho: xx, xz, zz
    drag: jax.Array  # [N, 2] roughness drag acceleration
    grad_c: jax.Array | None = None  # [N, 2] sum_b V_b grad_a W_ab (scheme "consistent")


def pair_sum(x):
    """sum_b x_ab of a pair array [K, N]: the sum over its neighbour axis, as a matrix-vector
    product with ones. jnp.sum(x, 0), a reduction over the leading axis, is 20 times slower on
    the CPU once N exceeds about 2 x 10^4 (measured: 7 ns against 0.35 ns per pair at
    N = 4 x 10^4, benchmarks/step_throughput.py), and a tree of row additions makes XLA fuse and
    recompute whole pair expressions inside each sum (a predictor-corrector step 9 times slower
    at N = 10^4). Used for the tangents of `pair_sums`."""
    return jnp.ones(x.shape[0], x.dtype) @ x


def _fused_sums(xs):
    zeros = tuple(jnp.zeros((), x.dtype) for x in xs)

    def add(a, b):
        return tuple(p + q for p, q in zip(a, b, strict=True))

    return lax.reduce(tuple(xs), zeros, add, (0,))


@jax.custom_jvp
def pair_sums(*xs):
    """(sum_b x_ab for x in xs): the neighbour sums of several pair arrays [K, N] as one
    variadic reduction, which XLA compiles into a single loop that computes every pair array
    from its inputs (gathers included) and accumulates all the sums, so that no pair array is
    written to memory. Each `pair_sum` instead materialises its operand, and the gathers its
    operands share, as [K, N] arrays (measured on this project's CPU: ten sums of one pass over
    2.4 x 10^5 pairs 0.69 to 0.87 of the products' time, benchmarks/pair_sum_forms.py; a whole
    predictor-corrector step 0.69 to 0.90, benchmarks/pair_kernels.py). The tangents are
    summed by `pair_sum`, since a generic reduction has no transpose (reverse-mode gradients
    then run through its products with ones)."""
    return _fused_sums(xs)


@pair_sums.defjvp
def _pair_sums_jvp(primals, tangents):
    return pair_sums(*primals), tuple(pair_sum(t) for t in tangents)


def materialised(x):
    """x [M, ...], computed and stored before the pass that gathers it. XLA otherwise fuses a
    neighbour-slot array's expression into the pair loop that gathers it; a concatenation (the
    ghosts' copies of their sources) then puts a branch and a second gather into every pair's
    arithmetic (measured on this project's CPU, benchmarks/diagnostics/step_terms.py
    --gathers: a three-sum pair loop over 2.4 x 10^5 pairs 2 to 2.7 times as long gathering
    from a concatenation as from a stored array). A scatter is not fused into its consumers;
    `lax.optimization_barrier` does not keep XLA's CPU compiler from fusing (measured: as slow
    as the concatenation). The values are x's, bit for bit."""
    return jnp.zeros_like(x).at[jnp.arange(x.shape[0])].set(x, unique_indices=True,
                                                           indices_are_sorted=True)


def pair_geometry(pos, nbrs: NeighborList, length, cfg: Config, pos_nb=None) -> Pairs:
    """Pair geometry of the list's targets `pos` [N, 2]; their neighbours' indices run over
    `pos_nb` [N + G, 2] (the particles and their surface ghosts), by default `pos` itself."""
    return pair_geometry_of(pos, nbrs.idx, length, cfg, pos_nb)


def pair_geometry_of(pos, idx, length, cfg: Config, pos_nb=None) -> Pairs:
    """`pair_geometry` of targets `pos` [n, 2] with neighbour indices idx [K, n] (a tile of a
    list)."""
    pos_nb = pos if pos_nb is None else pos_nb
    n = pos_nb.shape[0]
    j = jnp.minimum(idx, n - 1)  # [K, n]
    x, z = pos[:, 0], pos[:, 1]
    rx = minimum_image(x - take(pos_nb[:, 0], j), length, cfg.periodic)
    rz = z - take(pos_nb[:, 1], j)
    r2 = rx * rx + rz * rz
    h = cfg.h
    valid = (idx < n) & (r2 < (kernels.SUPPORT * h) ** 2)
    r = jnp.sqrt(jnp.where(valid, r2, h * h))  # guarded: padding pairs may sit at r = 0
    f = jnp.where(valid, kernels.grad_factor(r, h), 0.0)
    return Pairs(j=j, rx=rx, rz=rz, r2=r2, f=f, valid=valid)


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


def compute_rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config,
                  bed_slots: int = 0):
    """Evaluates Eqs. 16 and 17 for every particle (see `_rates`; bed_slots: `_bed_density`)."""
    return _rates(state, tags, nbrs, params, cfg, None, bed_slots=bed_slots)[1]


def drift_rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config, dt,
                bed_slots: int = 0):
    """One evaluation that also advances the density: rho' = rho + dt drho (fluid and bed), drho
    from this state's velocity gradient (pass 1), and the momentum equation evaluated with rho'
    (pass 2). Returns (rho', rates). This staggers density against velocity as the leapfrog
    integrator needs: density drifts with the half-step velocity like a position, so the
    acoustic (density-velocity) oscillation is integrated by the Stormer-Verlet scheme, which
    is stable, instead of by simultaneous explicit updates, which amplify it.
    """
    return _rates(state, tags, nbrs, params, cfg, dt, bed_slots=bed_slots)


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


def density_diffusion_term(rho, rho_nb, volume, pairs: Pairs, params: Params, cfg: Config):
    """The pair array whose neighbour sum is the delta-SPH density diffusion D_a = 2 delta h c_0
    sum_b psi_ab (x_b - x_a).grad_a W_ab V_b / |x_ab|^2 (Molteni & Colagrossi 2009, Antuono et
    al. 2010), with the hydrostatic part of the density difference taken out, psi_ab =
    (rho_b - rho_a) - (rho^H_b - rho^H_a) (Fourtakas et al. 2019), so that a hydrostatic column
    is not diffused towards uniform density; rho^H_b - rho^H_a = rho_0 g_n (z_a - z_b) / c_0^2
    for P = c_0^2 (rho - rho_0). Since grad_a W_ab = F_ab r_ab, (x_b - x_a).grad_a W_ab / |r|^2
    = -F_ab."""
    g_n = -params.gravity[..., 1]
    psi = (pairs.of(rho_nb) - rho) - cfg.rho0 * g_n * pairs.rz / cfg.sound_speed**2
    return -2.0 * cfg.delta * cfg.h * cfg.sound_speed * pairs.of(volume) * psi * pairs.f


def extrapolated_bed_density(rho, rho_nb, fluid_nb, pairs: Pairs, params: Params, cfg: Config,
                             vel_nb=None):
    """Config.bed_density = "extrapolated": each bed particle's density from its fluid
    neighbours, rho_w = sum_f W_wf (rho_f + rho_0 g_n (z_f - z_w) / c_0^2) / sum_f W_wf (the wall
    pressure of Adami, Hu & Adams 2012 for P = c_0^2 (rho - rho_0), with the body force's
    bed-normal part only: along a flat bed the pressure of a uniform flow does not vary).
    Particles without fluid neighbours keep `rho`. Returns [N] densities (fluid ones unchanged
    here; the caller picks the bed's).

    With vel_nb (Config.wall = "noslip") also returns the no-slip wall's velocities [N, 2],
    u_w = 2 v_wall - sum_f W_wf u_f / sum_f W_wf with v_wall = 0 (Adami et al. 2012): the fluid's
    velocity reversed into the bed, so that the no-slip plane lies on the wall's surface, midway
    between the first fluid and the first bed row, instead of on the bed row itself."""
    g_n = -params.gravity[..., 1]
    inside = pairs.valid & pairs.of(fluid_nb)
    w = jnp.where(inside, kernels.w(jnp.sqrt(jnp.where(inside, pairs.r2, cfg.h**2)), cfg.h), 0.0)
    # pairs.rz = z_w - z_f: the fluid particle's density carried down by -rz
    carried = pairs.of(rho_nb) - cfg.rho0 * g_n * pairs.rz / cfg.sound_speed**2
    terms = [w, w * carried]
    if vel_nb is not None:
        terms += [w * pairs.of(vel_nb[:, 0]), w * pairs.of(vel_nb[:, 1])]
    sums = pair_sums(*terms)
    den = sums[0]
    some = den > 0
    safe = jnp.where(some, den, 1.0)
    rho_w = jnp.where(some, sums[1] / safe, rho)
    if vel_nb is None:
        return rho_w
    return rho_w, -jnp.stack([jnp.where(some, sums[2] / safe, 0.0),
                              jnp.where(some, sums[3] / safe, 0.0)], -1)


def shepard_of_fluid(values_nb, fluid_nb, pairs: Pairs, cfg: Config):
    """sum_f W_af v_f / sum_f W_af over the fluid neighbours of each target (0 where none), for
    values v [N + G] over the neighbour slots: the no-slip wall's strain rate (Config.sps =
    "laplacian"), even into the bed."""
    inside = pairs.valid & pairs.of(fluid_nb)
    w = jnp.where(inside, kernels.w(jnp.sqrt(jnp.where(inside, pairs.r2, cfg.h**2)), cfg.h), 0.0)
    den, num = pair_sums(w, w * pairs.of(values_nb))
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)


CPU_TILE = 8192  # largest tile of targets on the CPU (Config.tile = None)


def tile_size(cfg: Config, n: int) -> int:
    """Targets per tile of a rate evaluation of n targets (0: one tile of all).

    Config.tile, if set, is the largest tile. By default on the CPU, up to 1.5 CPU_TILE targets
    are one tile (measured: 10^4 particles run as fast in one tile as any tiling, their pair
    arrays still fit the cache), and more are split into the fewest tiles of at most CPU_TILE
    of equal size (so that padding stays below 8 slots a tile). Other backends get one tile: a
    GPU wants the whole array in one kernel.
    """
    if cfg.tile is not None:
        largest = cfg.tile
    elif jax.default_backend() == "cpu" and n > 1.5 * CPU_TILE:
        largest = CPU_TILE
    else:
        return 0
    if largest <= 0 or n <= largest:
        return 0
    count = -(-n // largest)
    return 8 * -(-n // (8 * count))


class Tiles:
    """Evaluation of per-target functions over tiles of the targets of a neighbour list.

    `map(fn, **arrays)` calls fn with a dict of the targets' arrays (leading axis the targets)
    and "idx", the [K, tile] slice of the list, for each tile in turn (`lax.map`), and joins
    the per-target outputs. The pair arrays of one tile ([K, tile] each; 8192 targets make
    0.8 MB per array) stay in the CPU's cache; for the whole list they do not beyond about 10^4
    particles, and the evaluation becomes bound by memory bandwidth (measured, leapfrog step:
    4.5 ms at 10^4 particles, 158 ms untiled against 110 ms in tiles at 1.6 x 10^5). The pair
    geometry is recomputed in each pass of a tile rather than stored for all pairs. With size 0,
    or one tile's worth of targets, fn sees all targets at once.
    """

    def __init__(self, idx, pos_nb_count: int, size: int):
        self.idx, self.n = idx, idx.shape[1]
        self.size = size if 0 < size < self.n else 0
        if self.size:
            self.count = -(-self.n // self.size)
            pad = self.count * self.size - self.n
            k = idx.shape[0]
            idx = jnp.pad(idx, ((0, 0), (0, pad)), constant_values=pos_nb_count)
            self.idx_tiles = idx.reshape(k, self.count, self.size).transpose(1, 0, 2)

    def map(self, fn, **arrays):
        if not self.size:
            return fn({**arrays, "idx": self.idx})
        pad = self.count * self.size - self.n

        def tiled(a):
            a = jnp.pad(a, [(0, pad)] + [(0, 0)] * (a.ndim - 1))
            return a.reshape((self.count, self.size) + a.shape[1:])

        xs = {k: tiled(a) for k, a in arrays.items()}
        xs["idx"] = self.idx_tiles
        out = lax.map(fn, xs)
        return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[: self.n], out)


def _rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config, dt,
           split: bool = False, bed_slots: int = 0):
    """Evaluates Eqs. 16 and 17 for every particle; with dt, also advances the density (above).

    Fluid particles get the full momentum equation; bed (dummy) particles get only the continuity
    equation (their velocity is zero and fixed) and carry no SPS stress (the spec's **Choice**);
    buffer particles get nothing (their equations are not solved). With surface ghosts
    (`ghosts.py`) the sums run over the particles and their mirror images, and the rates are
    returned for the particles only.

    Scheme "k17" (spec sections 2 and 6): the pressure and SPS terms are summed as one stress:
    with s = (tau - P I) / rho^2,
    -sum m (P_a/rho_a^2 + P_b/rho_b^2) grad W + sum m (tau_a/rho_a^2 + tau_b/rho_b^2) . grad W
    = sum m (s_a + s_b) . grad W, the same sums in one pass with three gathered components.

    Scheme "consistent" (spec section 10) replaces, for fluid particles,
    - the velocity gradient by its corrected form L_a sum_b V_b (u_b - u_a) (x) grad_a W_ab (used
      by continuity and the SPS strain rate);
    - the pressure term by -(1 / rho_a) L_a sum_b V_b (P_b - P_a) grad_a W_ab, exact for a linear
      (hydrostatic) pressure on any arrangement, where the symmetric term leaves a zero-order
      residue of order P / h that is far larger than the g S0 that drives the flow;
    - the Shepard filter by delta-SPH density diffusion (`density_diffusion`);
    and returns grad C_a = sum_b V_b grad_a W_ab for the particle shifting of `integrate`.
    The SPS stress and laminar viscosity keep their symmetric forms (spec Eqs. 17, 12).

    With split=True also returns a dict of each particle's acceleration by term ("pressure",
    "sps", "laminar", "drag"; gravity is params.gravity), for momentum budgets.
    """
    ghosts_on = cfg.ghost_capacity > 0
    # targets: the N particles; neighbours: the N particles and, with ghosts, their G images
    # (suffix _nb: arrays over the neighbour slots, gathered with pairs.j). Each pass is a
    # function of one tile of targets (`over_tiles`), so that on the CPU its pair arrays stay
    # in cache; the neighbours' arrays are whole.
    src = nbrs.ghost_src
    ext = ghosts.extend(state, tags, nbrs, params, cfg)[0] if ghosts_on else state
    pos, vel, rho = state
    n = rho.shape[0]
    fluid = (tags.kind == FLUID) & tags.active
    solid = (tags.kind == BED) & tags.active
    buffer = buffer_mask(tags)
    m = params.mass
    tiles = Tiles(nbrs.idx, pos_nb_count=ext.rho.shape[0], size=tile_size(cfg, n))

    def geometry(t):
        return pair_geometry_of(t["pos"], t["idx"], params.length, cfg, ext.pos)

    def over_bed(fn, *args):
        """fn(tile) over the bed's slots: the first bed_slots slots, where the chunk's cell
        order puts the bed (falling back to every slot if a bed particle lies beyond them)."""
        def everywhere(*a):
            return tiles.map(lambda t: fn(t, *a), pos=pos, rho=rho_in)

        def in_head(*a):
            head = Tiles(nbrs.idx[:, :bed_slots], pos_nb_count=ext.rho.shape[0],
                         size=tile_size(cfg, bed_slots))
            part = head.map(lambda t: fn(t, *a), pos=pos[:bed_slots], rho=rho_in[:bed_slots])
            full = everywhere_shape(part)
            return jax.tree.map(lambda f, v: f.at[:bed_slots].set(v), full, part)

        def everywhere_shape(part):
            return jax.tree.map(lambda v: jnp.zeros((n,) + v.shape[1:], v.dtype), part)

        if 0 < bed_slots < n:
            return lax.cond(jnp.any(solid[bed_slots:]), everywhere, in_head, *args)
        return everywhere(*args)

    rho_in = rho
    if cfg.bed_extrapolated:  # the bed's density, set from the fluid above it
        # (and from the buffer particles, which carry the fluid's density beyond open ends)
        water = fluid | buffer
        fluid_nb = water if not ghosts_on else jnp.concatenate(
            [water, jnp.zeros(src.shape, bool)])

        def bed_fields(t):
            return extrapolated_bed_density(t["rho"], ext.rho, fluid_nb, geometry(t), params, cfg,
                                            vel_nb=ext.vel if cfg.noslip else None)

        fields = over_bed(bed_fields)
        rho_bed, vel_bed = fields if cfg.noslip else (fields, None)
        rho = jnp.where(solid, rho_bed, rho)
        ext = ext._replace(rho=jnp.concatenate([rho, ext.rho[n:]]))
        if cfg.noslip:  # the wall's velocity, seen by the sums only (the bed does not move)
            ext = ext._replace(vel=jnp.concatenate(
                [jnp.where(solid[:, None], vel_bed, vel), ext.vel[n:]]))

    # pass 1: velocity gradient -> continuity and SPS stress
    volume_nb = m / ext.rho

    def pass1(t):  # every neighbour sum of the pass in one fused reduction (`pair_sums`)
        pairs = geometry(t)
        terms = velocity_gradient_terms(t["vel"], volume_nb, pairs, ext.vel)[0]
        if cfg.consistent:
            wgt = pairs.of(volume_nb) * pairs.f
            terms += correction_terms(volume_nb, pairs) + [wgt * pairs.rx, wgt * pairs.rz]
            if cfg.delta > 0:
                terms.append(density_diffusion_term(t["rho"], ext.rho, volume_nb, pairs,
                                                    params, cfg))
        sums = pair_sums(*terms)
        out = {"grad_u": jnp.stack(sums[:4], -1)}
        if cfg.consistent:
            corr = correction_matrix(*sums[4:7], t["fluid"])
            dudx, dudz = corrected(corr, sums[0], sums[1])
            dwdx, dwdz = corrected(corr, sums[2], sums[3])
            out["grad_u"] = jnp.stack([dudx, dudz, dwdx, dwdz], -1)
            out["grad_c"] = jnp.stack(sums[7:9], -1)
            out["corr"] = corr
            if cfg.delta > 0:
                out["diffusion"] = sums[9]
        return out

    one = tiles.map(pass1, pos=pos, vel=vel, rho=rho, fluid=fluid)
    grad_u, grad_c, corr = one["grad_u"], one.get("grad_c"), one.get("corr")
    evolves = fluid if cfg.bed_extrapolated else fluid | solid  # (an extrapolated bed: set above)
    drho = jnp.where(evolves, -rho * (grad_u[:, 0] + grad_u[:, 3]), 0.0)
    if "diffusion" in one:
        drho = drho + jnp.where(fluid, one["diffusion"], 0.0)
    rho_nb = ext.rho
    if dt is not None:
        rho = rho + dt * drho  # drho is zero where the density does not evolve
        rho_nb = ghosts.mirror_density(rho, src, cfg) if ghosts_on else rho
    strain = turbulence.strain_rate_magnitude(*grad_u.T)
    nu_t = turbulence.eddy_viscosity(
        cfg.turbulence, strain, pos[:, 1], depth=params.depth, dp=cfg.dp,
        wake=params.wake, cs=params.cs,
    )
    # buffer particles carry the SPS stress of their own velocity field (their equations are not
    # solved, but fluid next to them would otherwise see a one-sided stress sum); bed: none
    nu_t = jnp.where(fluid | buffer, nu_t, 0.0)
    tau = jnp.stack(turbulence.sps_stress_over_rho(nu_t, *grad_u.T), -1)  # tau / rho
    laplacian = cfg.sps == "laplacian"
    if laplacian:
        # Morris's form: the SPS force as the laminar term's pair sum with each pair's eddy
        # viscosity (Config.sps); it needs the neighbours' strain rates: the fluid's (and the
        # buffers'), the no-slip wall's from the fluid (even), a dummy wall's none; a ghost its
        # source's (even). tau (for diagnostics) is unchanged.
        strain_own = jnp.where(fluid | buffer, strain, 0.0)
        strain_nb = strain_own
        if ghosts_on:
            strain_nb = jnp.concatenate([strain_own, strain_own[src]])
        if cfg.noslip:
            def bed_strain(t):
                return shepard_of_fluid(strain_nb, fluid_nb, geometry(t), cfg)

            strain_own = jnp.where(solid, over_bed(bed_strain), strain_own)
            strain_nb = strain_own if not ghosts_on else jnp.concatenate(
                [strain_own, strain_own[src]])
        strain_nb = materialised(strain_nb)
        tau_sum = jnp.zeros_like(tau)  # the stress sum then carries the pressure alone (k17)
    elif cfg.noslip:
        # the divergence form over the no-slip wall: the bed carries the fluid's stress (even),
        # as the wall's velocity carries the fluid's reversed
        tau_fluid = jnp.where((fluid | buffer)[:, None], tau, 0.0)
        tau_fluid_nb = tau_fluid if not ghosts_on else jnp.concatenate(
            [tau_fluid, tau_fluid[src] * jnp.asarray(ghosts.TAU_PARITY, tau.dtype)])

        def bed_tau(t):
            pairs = geometry(t)
            return jnp.stack([shepard_of_fluid(tau_fluid_nb[:, c], fluid_nb, pairs, cfg)
                              for c in range(3)], -1)

        tau_sum = jnp.where(solid[:, None], over_bed(bed_tau), tau_fluid)
    else:
        tau_sum = tau
    # a ghost carries its source's stress, the shear stress reversed
    tau_nb = tau_sum
    if ghosts_on:
        tau_nb = jnp.concatenate([tau_sum, tau_sum[src] * jnp.asarray(ghosts.TAU_PARITY,
                                                                      tau.dtype)])

    # pass 2: momentum, pressure + SPS as one stress, laminar viscosity beside it
    p = pressure.equation_of_state(rho, rho0=cfg.rho0, c0=cfg.sound_speed)
    inv_rho = 1.0 / rho
    if ghosts_on:
        p_nb = pressure.equation_of_state(rho_nb, rho0=cfg.rho0, c0=cfg.sound_speed)
        inv_rho_nb = 1.0 / rho_nb
    else:  # the neighbours are the particles themselves
        p_nb, inv_rho_nb = p, inv_rho
    if cfg.consistent:
        p_r2, p_r2_nb = jnp.zeros_like(p), jnp.zeros_like(p_nb)
    else:
        p_r2, p_r2_nb = p * inv_rho * inv_rho, p_nb * inv_rho_nb * inv_rho_nb
    s_t = jnp.stack([tau_sum[:, 0] * inv_rho - p_r2, tau_sum[:, 1] * inv_rho,
                     tau_sum[:, 2] * inv_rho - p_r2], -1)
    sxx_nb = tau_nb[:, 0] * inv_rho_nb - p_r2_nb
    sxz_nb = tau_nb[:, 1] * inv_rho_nb
    szz_nb = tau_nb[:, 2] * inv_rho_nb - p_r2_nb
    volume_new_nb = m / rho_nb  # (after the density update)

    def pass2(t):
        pairs = geometry(t)
        sv = t["s"]
        du = pairs.of(ext.vel[:, 0]) - t["vel"][:, 0]  # u_b - u_a; u_ab = -du
        dw = pairs.of(ext.vel[:, 1]) - t["vel"][:, 1]
        mf = m * pairs.f
        if laplacian:
            # the laminar and the pair's eddy viscosity (at its midpoint,
            # turbulence.pair_eddy_viscosity) share the laminar coefficient's geometric factor
            # (`viscosity.laminar_pair_coefficient`), 4 q nu with q = |r|^2 / ((rho_a + rho_b)
            # (|r|^2 + eta^2)); the moment n_a = -sum_b V_b F_ab r^2 / (r^2 + eta^2) z_ab^2 (what
            # the operator gives for u = z^2 / 2: 0.981 on the square lattice at h = 1.2 d_p, 1
            # in the continuum), by which the viscous sum is divided so that it is exact for any
            # quadratic u(z) on a complete support, takes r^2 / (r^2 + eta^2) = q (rho_a +
            # rho_b): one division for the three (the pair loops are scalar code, in which a
            # division costs several multiplications)
            rho_sum = t["rho"] + pairs.of(rho_nb)
            q = pairs.r2 / (rho_sum * (pairs.r2 + cfg.eta2_factor * cfg.h**2))
            nu_pair = turbulence.pair_eddy_viscosity_per_pair(
                cfg.turbulence, t["strain"], pairs.of(strain_nb), t["pos"][:, 1] - 0.5 * pairs.rz,
                depth=params.depth, dp=cfg.dp, wake=params.wake, cs=params.cs)
            coef = -mf * 4.0 * q * (params.nu + nu_pair)
            visc = [coef * du, coef * dw,
                    -pairs.of(volume_new_nb) * pairs.f * q * rho_sum * pairs.rz * pairs.rz]
        # every neighbour sum of the pass in one fused reduction (`pair_sums`): the stress and
        # laminar sum (x, z; with the Laplacian form the symmetric pressure alone, or nothing for
        # scheme "consistent", whose pressure is the corrected one and whose stress sum is then
        # zero), then the corrected pressure's raw sum or, for split=True, the symmetric pressure
        # (k17), then the SPS and laminar terms alone
        terms = []
        if not (laplacian and cfg.consistent):
            cxx = sv[:, 0] + pairs.of(sxx_nb)
            cxz = sv[:, 1] + pairs.of(sxz_nb)
            czz = sv[:, 2] + pairs.of(szz_nb)
            if laplacian:
                terms = [mf * (cxx * pairs.rx + cxz * pairs.rz),
                         mf * (cxz * pairs.rx + czz * pairs.rz)]
            else:
                vc = viscosity.laminar_pair_coefficient(
                    t["rho"], pairs.of(rho_nb), pairs.r2, nu=params.nu,
                    eta2=cfg.eta2_factor * cfg.h**2)
                terms = [mf * (cxx * pairs.rx + cxz * pairs.rz - vc * du),
                         mf * (cxz * pairs.rx + czz * pairs.rz - vc * dw)]
        n_stress = len(terms)
        if cfg.consistent:
            wp = pairs.of(volume_new_nb) * (pairs.of(p_nb) - t["p"]) * pairs.f
            terms += [wp * pairs.rx, wp * pairs.rz]
        n_visc = len(terms)
        if laplacian:
            terms += visc
        n_split = len(terms)
        if split and laplacian:
            coef_t = -mf * 4.0 * q * nu_pair
            terms += [coef_t * du, coef_t * dw]  # the turbulent part alone
        elif split:
            if not cfg.consistent:
                c_p = t["p_r2"] + pairs.of(p_r2_nb)
                terms += [-mf * c_p * pairs.rx, -mf * c_p * pairs.rz]
                cxx = sv[:, 0] + t["p_r2"] + pairs.of(tau_nb[:, 0] * inv_rho_nb)
                czz = sv[:, 2] + t["p_r2"] + pairs.of(tau_nb[:, 2] * inv_rho_nb)
            terms += [mf * (cxx * pairs.rx + cxz * pairs.rz),
                      mf * (cxz * pairs.rx + czz * pairs.rz), -mf * vc * du, -mf * vc * dw]
        sums = pair_sums(*terms)
        if n_stress:
            out = {"acc": jnp.stack(sums[:2], -1)}
        else:
            out = {"acc": jnp.zeros_like(t["vel"])}
        if cfg.consistent:
            gpx, gpz = corrected(t["corr"], sums[n_stress], sums[n_stress + 1])
            out["pressure"] = -jnp.stack([gpx, gpz], -1) * t["inv_rho"][:, None]
        else:
            out["pressure"] = jnp.stack(sums[2:4], -1) if split and not laplacian else None
        if laplacian:  # the viscous sum over its moment, exact for a quadratic u(z)
            moment = sums[n_visc + 2]
            norm = 1.0 / jnp.where(moment > 0.25, moment, 1.0)
            viscous = jnp.stack(sums[n_visc:n_visc + 2], -1) * norm[:, None]
            out["acc"] = out["acc"] + viscous
            if split:
                out["sps"] = jnp.stack(sums[n_split:n_split + 2], -1) * norm[:, None]
                out["laminar"] = viscous - out["sps"]
                if not cfg.consistent:  # the stress sum held the symmetric pressure alone
                    out["pressure"] = jnp.stack(sums[:2], -1)
        elif split:
            out["sps"] = jnp.stack(sums[4:6], -1)
            out["laminar"] = jnp.stack(sums[6:8], -1)
        return out

    extra = {"corr": corr} if cfg.consistent else {}
    if laplacian:
        extra["strain"] = jnp.where(fluid | buffer, strain, 0.0)
    two = tiles.map(pass2, pos=pos, vel=vel, rho=rho, s=s_t, p=p, inv_rho=inv_rho, p_r2=p_r2,
                    **extra)
    acc = two["acc"] + params.gravity
    if cfg.consistent:
        acc = acc + two["pressure"]

    if cfg.drag:
        drag = roughness.drag_acceleration(
            vel, pos[:, 1], rd=params.rd, ds=params.sphere_diameter, dp=cfg.dp, cd=params.cd,
            dveldz=grad_u[:, 1::2], points=cfg.drag_points,
        )
    else:
        drag = jnp.zeros_like(vel)
    drag = jnp.where(fluid[:, None], drag, 0.0)
    acc = jnp.where(fluid[:, None], acc + drag, 0.0)
    out = Rates(drho=drho, acc=acc, nu_t=nu_t, grad_u=grad_u, tau=tau, drag=drag, grad_c=grad_c)
    if not split:
        return rho, out
    terms = {"pressure": two["pressure"], "sps": two["sps"], "laminar": two["laminar"],
             "drag": drag}
    terms = {k: jnp.where(fluid[:, None], v, 0.0) for k, v in terms.items()}
    return rho, out, terms


def acceleration_terms(state: State, tags: Tags, nbrs: NeighborList, params: Params,
                       cfg: Config):
    """Each particle's acceleration by term: a dict of [N, 2] arrays "pressure", "sps",
    "laminar" and "drag" (fluid particles; gravity, params.gravity, is the rest of Rates.acc)."""
    return _rates(state, tags, nbrs, params, cfg, None, split=True)[2]


def layer_shear_stress(state: State, tags: Tags, nbrs: NeighborList, params: Params,
                       cfg: Config, planes):
    """The shear stress each term carries into the layer of fluid above each plane, for any
    scheme: tau_k(z0) / rho_0 = -sum_{a fluid, z_a >= z0} m a_x^k / (rho_0 L), the x-force per
    unit bed length that term k exerts on the fluid above z0, reversed (what that fluid exerts on
    the rest). For pairwise antisymmetric forces (scheme "k17") the forces within the layer cancel
    and this is `plane_shear_stress`; the corrected pressure term of scheme "consistent" is not
    pairwise, and this is the form in which its budget still closes: a steady uniform flow has
    sum_k tau_k(z0) + the Reynolds stress = g_x (mass above z0) / (rho_0 L), "weight_above".

    Returns a dict of [P] arrays: "pressure", "sps", "laminar", "drag" and "weight_above".
    """
    terms = acceleration_terms(state, tags, nbrs, params, cfg)
    fluid = (tags.kind == FLUID) & tags.active
    z = state.pos[:, 1]
    planes = jnp.asarray(planes, z.dtype)
    above = fluid[None, :] & (z[None, :] >= planes[:, None])  # [P, N]
    scale = params.mass / (cfg.rho0 * params.length)
    out = {k: -scale * jnp.sum(jnp.where(above, a[None, :, 0], 0.0), 1) for k, a in terms.items()}
    out["weight_above"] = params.gravity[0] * scale * jnp.sum(above, 1)
    return out


def shepard_density(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config):
    """Shepard filter rho_a = sum_b m_b W_ab / sum_b (m_b / rho_b) W_ab, the sums including b = a.

    Applied to fluid and bed particles; buffer particles keep their density. With surface
    ghosts the sums include them.
    """
    ext = ghosts.extend(state, tags, nbrs, params, cfg)[0] if cfg.ghost_capacity else state
    pos, _, rho = state
    pairs = pair_geometry(pos, nbrs, params.length, cfg, ext.pos)
    h = cfg.h
    wab = jnp.where(pairs.valid, kernels.w(jnp.sqrt(jnp.where(pairs.valid, pairs.r2, 0.0)), h), 0.0)
    w0 = kernels.w(jnp.zeros((), rho.dtype), h)
    sum_w, sum_v = pair_sums(wab, wab / pairs.of(ext.rho))
    num = w0 + sum_w  # uniform mass: m cancels
    den = w0 / rho + sum_v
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
    if cfg.ghost_capacity or cfg.consistent:
        raise ValueError("plane_shear_stress sums pairwise forces of the k17 scheme without"
                         " ghosts; use layer_shear_stress for this configuration")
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
