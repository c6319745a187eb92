"""Reduced 1D models of uniform open-channel flow: the steady column (spec section 9).

    0 = g_x + d/dz[(nu_0 + nu_t) du/dz] - C_d W_d(z) u|u| / (2 d_s),   u(0) = 0,  tau(H) = 0,

with the particle solver's own closures: nu_t from Eqs. 7 to 10 (|S| = |du/dz|), W_d from Eq. 20,
the drag of Eqs. 11 and 12. Two discretisations:

- "continuum" (`continuum.py`): finite volumes on a stretched grid, second order in 1 / n_cells;
- "lattice" (`lattice.py`): the SPH sums of Eq. 17 on the frozen lattice of a uniform 2D run,
  what the particle solver would give if its particles stayed ordered.

    cfg = ColumnConfig(model="continuum", dp=0.002, turbulence="mixing-length")
    prof = steady_profile(params, cfg)          # jit-compiled; vmap it over params
    depth_mean_velocity(prof), interpolate(prof, z)
    scene = jaxsph.channel(..., velocity=profile_for_scene(params, cfg))

Gradients of any function of the profile w.r.t. the traced parameters (R_d, S0, H, C_d, ...) come
from implicit differentiation of the steady state, never from the Newton iterations.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from jaxsph.columns import continuum, lattice
from jaxsph.columns.common import (
    MODELS,
    ColumnConfig,
    ColumnProfile,
    depth_mean_velocity,
    interpolate,
)
from jaxsph.columns.continuum import continuum_column
from jaxsph.columns.lattice import lattice_column, lattice_moments
from jaxsph.scenes import check_channel
from jaxsph.state import Params, row_count

__all__ = [
    "MODELS", "ColumnConfig", "ColumnProfile", "continuum_column", "depth_mean_velocity",
    "interpolate", "lattice_column", "lattice_moments", "profile_for_scene", "split_profile",
    "steady_profile",
]

_SCALAR_NDIM = Params(*([0] * 11), 1)  # ndim of one member's fields (body_force is [2])


def _batch_axes(params: Params):
    """in_axes of a batched `Params` (0 where a field has a leading batch axis), or None."""
    axes = Params(*[0 if np.ndim(x) > d else None for x, d in zip(params, _SCALAR_NDIM,
                                                                   strict=True)])
    return axes if any(a == 0 for a in axes) else None


def _is_concrete(params: Params) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in params)


def _check_concrete(params: Params, cfg: ColumnConfig):
    """Eager checks of concrete inputs, member by member; raises ValueError naming the member."""
    fields = {k: np.asarray(getattr(params, k), float) for k in
              ("depth", "slope", "rd", "sphere_diameter")}
    shape = np.broadcast_shapes(*(v.shape for v in fields.values()))
    for index in np.ndindex(shape):
        member = {k: float(np.broadcast_to(v, shape)[index]) for k, v in fields.items()}
        where = f" (batch member {index})" if shape else ""
        try:
            check_channel(**member, dp=cfg.dp, length=None)
        except ValueError as err:
            raise ValueError(f"{err}{where}") from None
        if cfg.model == "lattice":
            n = row_count(member["depth"], cfg.dp)
            if n > cfg.rows:
                raise ValueError(
                    f"H = {member['depth']} m needs {n} lattice rows at d_p = {cfg.dp} m but"
                    f" ColumnConfig.max_rows holds {cfg.rows}; set max_rows >= {n} (or"
                    f" max_depth >= {member['depth']}){where}"
                )


def steady_profile(params: Params, cfg: ColumnConfig) -> ColumnProfile:
    """The steady column profile of `cfg.model` for `params`.

    Concrete inputs are checked eagerly (depth, slope, R_d, rows); traced inputs (inside jit,
    vmap or grad) are not, and report failure through `ColumnProfile.converged` instead. A
    `Params` whose fields carry a leading batch axis is solved member by member (vmapped); under
    jax.vmap pass one member's fields, as usual.

    Args:
      params: `Params` from `jaxsph.make_params` (length, mass and body_force[1] are unused).
      cfg: static `ColumnConfig`.

    Returns:
      `ColumnProfile`, with a leading batch axis for batched params.
    """
    if cfg.model == "continuum":
        solve = continuum_column
    elif cfg.model == "lattice":
        solve = lattice_column
    else:
        raise ValueError(f"unknown column model {cfg.model!r}; expected one of {MODELS}")
    if _is_concrete(params):
        _check_concrete(params, cfg)
    axes = _batch_axes(params)
    if axes is None:
        return solve(params, cfg)
    return jax.vmap(lambda p: solve(p, cfg), in_axes=(axes,))(params)


def split_profile(params: Params, dp, drag_on, static: ColumnConfig) -> ColumnProfile:
    """`steady_profile` of one parameter set with d_p and the drag switch traced and `static`
    the compiled part of the configuration (`common.split_static`): for callers that jit over
    it themselves, so that configurations differing only in d_p share their program. No eager
    checks (the caller checks its inputs)."""
    if static.model == "continuum":
        return continuum.compiled(params, dp, drag_on, static)
    if static.model == "lattice":
        return lattice.compiled(params, dp, drag_on, static)
    raise ValueError(f"unknown column model {static.model!r}; expected one of {MODELS}")


def profile_for_scene(params: Params, cfg: ColumnConfig) -> Callable[[np.ndarray], np.ndarray]:
    """A host numpy u(z) of the steady column, for `jaxsph.channel(..., velocity=...)`.

    Linear interpolation of the profile, u = 0 at and below the bed (z <= 0), constant above the
    top entry. Raises RuntimeError if the column did not converge.

    Args:
      params: one (unbatched) parameter set, concrete.
      cfg: static `ColumnConfig`; use the 2D run's d_p and turbulence model.
    """
    if _batch_axes(params) is not None:
        raise ValueError("profile_for_scene takes one parameter set, not a batch")
    prof = steady_profile(params, cfg)
    if not bool(prof.converged):
        raise RuntimeError(
            f"the {cfg.model} column did not converge (residual {float(prof.residual):.3g} after"
            f" {int(prof.iterations)} iterations); raise max_iter or tol"
        )
    mask = np.asarray(prof.mask)
    z = np.concatenate([[0.0], np.asarray(prof.z, float)[mask]])
    u = np.concatenate([[0.0], np.asarray(prof.u, float)[mask]])

    def velocity(zq):
        zq = np.asarray(zq, float)
        return np.where(zq > 0.0, np.interp(zq, z, u), 0.0)

    return velocity
