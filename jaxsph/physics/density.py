"""The density terms of the rate passes and the density filter: delta-SPH density diffusion,
the extrapolated bed's density (with the no-slip wall's velocity), the Shepard average over fluid
neighbours that carries the fluid's fields into the no-slip wall, and the Shepard filter.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph import ghosts, kernels
from jaxsph.neighbors import NeighborList
from jaxsph.physics.pairs import Pairs, pair_geometry, pair_sums
from jaxsph.state import BED, FLUID, Config, Params, State, Tags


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
    values v [N + G] (or [N + G, C], C columns in the same pass) over the neighbour slots: the
    no-slip wall's strain rate (Config.sps = "laplacian") or SPS stress (its divergence form),
    even into the bed."""
    inside = pairs.valid & pairs.of(fluid_nb)
    w = jnp.where(inside, kernels.w(jnp.sqrt(jnp.where(inside, pairs.r2, cfg.h**2)), cfg.h), 0.0)
    columns = [values_nb] if values_nb.ndim == 1 else [values_nb[:, c]
                                                       for c in range(values_nb.shape[1])]
    den, *nums = pair_sums(w, *(w * pairs.of(v) for v in columns))
    safe = jnp.where(den > 0, den, 1.0)
    out = [jnp.where(den > 0, num / safe, 0.0) for num in nums]
    return out[0] if values_nb.ndim == 1 else jnp.stack(out, -1)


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
