"""The right-hand side of the particle equations: d rho / dt (Eq. 16) and du / dt (Eq. 17).

Two passes over the neighbour list per evaluation:
1. velocity gradient (du_i/dx_j)_a = sum_b V_b (u_b - u_a)_i (grad_a W_ab)_j, from which both the
   continuity equation (d rho_a / dt = -rho_a tr(du/dx), algebraically identical to Eq. 16) and the
   SPS stress follow;
2. the momentum sum: pressure, laminar viscosity and SPS stress in one pass, since all three are
   m_b F_ab times a pair vector, plus gravity and roughness drag.

The pair machinery is `physics.pairs`, the gradient and density terms `physics.gradients` and
`physics.density`, the momentum budgets `physics.budgets`; their public names are importable from
here too.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxsph import ghosts
from jaxsph.neighbors import NeighborList
from jaxsph.physics import pressure, roughness, turbulence, viscosity
from jaxsph.physics.density import (  # noqa: F401 (re-exported)
    density_diffusion_term,
    extrapolated_bed_density,
    shepard_density,
    shepard_of_fluid,
)
from jaxsph.physics.gradients import (  # noqa: F401 (re-exported)
    corrected,
    correction_matrix,
    correction_terms,
    velocity_gradient,
    velocity_gradient_terms,
)
from jaxsph.physics.pairs import (  # noqa: F401 (re-exported)
    CPU_TILE,
    Pairs,
    Tiles,
    _fused_sums,
    materialised,
    pair_geometry,
    pair_geometry_of,
    pair_sum,
    pair_sums,
    take,
    tile_size,
)
from jaxsph.state import BED, FLUID, Config, Params, State, Tags, buffer_mask

_BUDGETS = ("layer_shear_stress", "plane_shear_stress")


def __getattr__(name):
    # the budgets use compute_rates, so they are imported from here lazily (no import cycle)
    if name in _BUDGETS:
        from jaxsph.physics import budgets

        return getattr(budgets, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class Rates(NamedTuple):
    """Time derivatives and the quantities the time step and diagnostics need."""

    drho: jax.Array  # [N]
    acc: jax.Array  # [N, 2]
    nu_t: jax.Array  # [N] eddy viscosity
    grad_u: jax.Array  # [N, 4]: du/dx, du/dz, dw/dx, dw/dz
    tau: jax.Array  # [N, 3] SPS stress / rho: xx, xz, zz
    drag: jax.Array  # [N, 2] roughness drag acceleration
    grad_c: jax.Array | None = None  # [N, 2] sum_b V_b grad_a W_ab (scheme "consistent")


def compute_rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config,
                  bed_slots: int = 0):
    """Evaluates Eqs. 16 and 17 for every particle (see `_rates`)."""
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


def _rates(state: State, tags: Tags, nbrs: NeighborList, params: Params, cfg: Config, dt,
           split: bool = False, bed_slots: int = 0):
    """Evaluates Eqs. 16 and 17 for every particle; with dt, also advances the density (above).

    bed_slots: the bed particles are in the first bed_slots slots, where the extrapolated bed
    is evaluated (`integrate.make_step`); 0: anywhere.
    Any parameter but the period L may be one value per particle ([N], body_force [N, 2]; dt
    too): the members of a stacked system (`jaxsph.stacked`), with no pair between members,
    so that a pair term takes its target's values, which are its neighbour's too.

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
    # parameters with one value per particle go into the passes as the tiles' own fields
    pfields = {"param_" + k: v for k, v in params._asdict().items()
               if jnp.ndim(v) > (k == "body_force")}
    m_nb = params.mass
    if jnp.ndim(m_nb) and ghosts_on:
        m_nb = jnp.concatenate([params.mass, params.mass[src]])
    tiles = Tiles(nbrs.idx, pos_nb_count=ext.rho.shape[0], size=tile_size(cfg, n))

    def at(t):
        """The parameters of a tile's targets."""
        return params._replace(**{k[6:]: t[k] for k in pfields})

    def geometry(t):
        return pair_geometry_of(t["pos"], t["idx"], at(t).length, cfg, ext.pos)

    def over_bed(fn, *args):
        """fn(tile) over the bed's slots: the first bed_slots slots, where the chunk's cell
        order puts the bed (falling back to every slot if a bed particle lies beyond them)."""
        def everywhere(*a):
            return tiles.map(lambda t: fn(t, *a), pos=pos, rho=rho_in, **pfields)

        def in_head(*a):
            head = Tiles(nbrs.idx[:, :bed_slots], pos_nb_count=ext.rho.shape[0],
                         size=tile_size(cfg, bed_slots))
            part = head.map(lambda t: fn(t, *a), pos=pos[:bed_slots], rho=rho_in[:bed_slots],
                            **{k: v[:bed_slots] for k, v in pfields.items()})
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
            return extrapolated_bed_density(t["rho"], ext.rho, fluid_nb, geometry(t), at(t), cfg,
                                            vel_nb=ext.vel if cfg.noslip else None)

        fields = over_bed(bed_fields)
        rho_bed, vel_bed = fields if cfg.noslip else (fields, None)
        rho = jnp.where(solid, rho_bed, rho)
        ext = ext._replace(rho=jnp.concatenate([rho, ext.rho[n:]]))
        if cfg.noslip:  # the wall's velocity, seen by the sums only (the bed does not move)
            ext = ext._replace(vel=jnp.concatenate(
                [jnp.where(solid[:, None], vel_bed, vel), ext.vel[n:]]))

    # pass 1: velocity gradient -> continuity and SPS stress
    volume_nb = m_nb / ext.rho

    def pass1(t):  # every neighbour sum of the pass in one fused reduction (`pair_sums`)
        pairs = geometry(t)
        terms = velocity_gradient_terms(t["vel"], volume_nb, pairs, ext.vel)[0]
        if cfg.consistent:
            wgt = pairs.of(volume_nb) * pairs.f
            terms += correction_terms(volume_nb, pairs) + [wgt * pairs.rx, wgt * pairs.rz]
            if cfg.delta > 0:
                terms.append(density_diffusion_term(t["rho"], ext.rho, volume_nb, pairs,
                                                    at(t), cfg))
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

    one = tiles.map(pass1, pos=pos, vel=vel, rho=rho, fluid=fluid, **pfields)
    grad_u, grad_c, corr = one["grad_u"], one.get("grad_c"), one.get("corr")
    evolves = fluid if cfg.bed_extrapolated else fluid | solid  # (an extrapolated bed: set above)
    drho = jnp.where(evolves, -rho * (grad_u[:, 0] + grad_u[:, 3]), 0.0)
    if "diffusion" in one:
        drho = drho + jnp.where(fluid, one["diffusion"], 0.0)
    rho_nb = ext.rho
    if dt is not None:  # (dt [N] for a stacked system)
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

        def bed_tau(t):  # the three components in one pass
            return shepard_of_fluid(tau_fluid_nb, fluid_nb, geometry(t), cfg)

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
    volume_new_nb = m_nb / rho_nb  # (after the density update)

    def pass2(t):
        pairs = geometry(t)
        pt = at(t)
        sv = t["s"]
        du = pairs.of(ext.vel[:, 0]) - t["vel"][:, 0]  # u_b - u_a; u_ab = -du
        dw = pairs.of(ext.vel[:, 1]) - t["vel"][:, 1]
        mf = pt.mass * pairs.f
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
            # the pair's eddy viscosity as a pair array of its own, computed before the fused
            # sums: XLA's CPU code vectorises an elementwise loop but not the reduction's, in
            # which the closure's ~45 operations per pair cost 7.0 ns against 1.3 ns here (the
            # values bit for bit the same; measured, benchmarks/diagnostics/step_terms.py
            # --closure; a default step at 10^4 particles 1.25 times as fast, on the
            # calibration's scenes of a few hundred 1.03 to 1.08: bucket_against_commit.py)
            nu_pair = materialised(turbulence.pair_eddy_viscosity_per_pair(
                cfg.turbulence, t["strain"], pairs.of(strain_nb), t["pos"][:, 1] - 0.5 * pairs.rz,
                depth=pt.depth, dp=cfg.dp, wake=pt.wake, cs=pt.cs))
            coef = -mf * 4.0 * q * (pt.nu + nu_pair)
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
                    t["rho"], pairs.of(rho_nb), pairs.r2, nu=pt.nu,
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
                    **extra, **pfields)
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
