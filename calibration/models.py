"""The model levels a calibration can use, behind one interface.

    model = ColumnModel(ColumnConfig(model="lattice", dp=0.002))   # or "continuum"
    model = SphModel(dp=0.004, spinup=0.1, average=0.05)          # the 2D particle solver
    ev = model.evaluate(rd, targets, weights)   # one vmapped batch: objective, metrics, model
                                                # velocity at the data elevations (gradient=True:
                                                # and d objective / d R_d)

`targets` (`Targets`) holds the reference profiles of the batch members, padded to one length.
Every member is independent, so a batch of the twelve tests x a grid of R_d values is one call.

Column models: one jitted program, `jax.vmap` over members of the objective through
`jaxsph.columns.steady_profile` (of `jax.value_and_grad` of it when a descent asks for the
gradient: a second program); its gradient is the exact implicit gradient of
the steady column. Batches are padded to a multiple of `bucket` members (copies of the last) and
evaluated `bucket` members at a time, so that a sweep and its refinements (or a descent), of one
test or of twelve, reuse one compiled program instead of compiling one per batch size (each
compilation costs several seconds on a small CPU).

The 2D model (`SphModel`, sph.py) evaluates through `jaxsph.runner.run_channels`; its gradients
come from a separate differentiated rollout (see sph.py).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from calibration import losses
from jaxsph import make_params, row_count
from jaxsph.columns import (
    ColumnConfig,
    depth_mean_velocity,
    interpolate,
    split_profile,
    steady_profile,
)
from jaxsph.columns.common import split_static
from jaxsph.datum import integral_below

MIN_ROWS = 10  # the particle solver's fewest rows over the depth (jaxsph.scenes.MIN_ROWS)


class Targets(NamedTuple):
    """Reference profiles of B batch members, padded to M points (arrays, a pytree).

    Attributes:
      z, u: [B, M] elevations above each profile's datum [m] and velocities [m/s]; padded
        points continue z upwards.
      mask: [B, M] bool, the real points (first in each row).
      depth, slope, sphere_diameter, bulk: [B] H above the datum [m], S0, d_s [m], reference U
        [m/s].
      gain, offset: [B] the datum (`jaxsph.datum.Datum`) as data: the model's z and depth are
        the profile's plus gain (R_d - offset) (gain 1: crest, 0: bed), so that both readings
        share one compiled program and the datum's R_d-dependence is differentiated.
      flux: [B] 1 where `bulk` is a measured bulk velocity (a flume test's discharge over H:
        compared with the model's mean over H above the datum, `jaxsph.datum`), 0 where it is
        the profile's own depth mean (compared with the same quadrature of the model at z).
    """

    z: jax.Array
    u: jax.Array
    mask: jax.Array
    depth: jax.Array
    slope: jax.Array
    sphere_diameter: jax.Array
    bulk: jax.Array
    gain: jax.Array
    offset: jax.Array
    flux: jax.Array

    def shift(self, rd):
        """z_model - z_data = gain (R_d - offset) [m] (traced)."""
        return self.gain * (rd - self.offset)

    def model_depth(self, rd):
        """The model's depth above its zero-velocity plane [m] (traced)."""
        return self.depth + self.shift(rd)

    def comparable_bulk(self, u_above, u_model):
        """The bulk velocity to compare with `bulk`, from a model's mean over H above the datum
        (u_above [B]) and its velocities at z (u_model [B, M]): the first where the reference
        is a measured U, the profile quadrature of u_model where it is a profile's mean."""
        quad = losses.depth_mean(self.z, u_model, self.mask, self.depth, self.gain)
        return self.flux * u_above + (1.0 - self.flux) * quad

    def model_bulk(self, rd, mean_u, z_nodes, u_nodes, u_model):
        """The model's bulk velocity as the reference's is defined (see `flux`): its mean over
        H above the datum (`jaxsph.datum.bulk_velocity`, from its depth mean <u> and its
        profile nodes, model z), or the profile quadrature of its velocities u_model at z."""
        above = (mean_u * self.model_depth(rd) - integral_below(z_nodes, u_nodes, self.shift(rd))
                 ) / self.depth
        return self.comparable_bulk(above, u_model)


class Evaluation(NamedTuple):
    """What `evaluate` returns for B members (host numpy).

    Attributes:
      objective: [B] the loss [m/s]; inf where the model failed.
      grad: [B] d objective / d R_d [1/s] (nan where not computed).
      metrics: dict of [B] arrays (losses.METRICS, U_model, U_data).
      u_model: [B, M] model velocity at the reference elevations [m/s].
      ok: [B] bool, the model converged (column) or stayed stable (2D).
    """

    objective: np.ndarray
    grad: np.ndarray
    metrics: dict
    u_model: np.ndarray
    ok: np.ndarray


def make_targets(profiles, repeats: int = 1, dtype=None) -> Targets:
    """Targets of the profiles, each repeated `repeats` times in a row (member k * repeats + j)."""
    m = max(len(p.z) for p in profiles)
    dtype = dtype or jnp.zeros(()).dtype
    z = np.zeros((len(profiles), m))
    u = np.zeros((len(profiles), m))
    mask = np.zeros((len(profiles), m), bool)
    for i, p in enumerate(profiles):
        n = len(p.z)
        dz = p.z[-1] - p.z[-2]
        z[i, :n], u[i, :n], mask[i, :n] = p.z, p.u, True
        z[i, n:] = p.z[-1] + dz * np.arange(1, m - n + 1)  # keeps z increasing, never used
        u[i, n:] = p.u[-1]
    col = lambda name: np.array([getattr(p, name) for p in profiles], float)  # noqa: E731
    arrays = [z, u, mask, col("depth"), col("slope"), col("sphere_diameter"),
              np.array([np.nan if p.bulk_velocity is None else p.bulk_velocity
                        for p in profiles]),
              np.array([p.datum.gain for p in profiles]),
              np.array([p.datum.offset for p in profiles]), col("measured_bulk")]
    arrays = [np.repeat(a, repeats, axis=0) for a in arrays]
    # (converted on the host: a device-side conversion compiles a program per shape)
    return Targets(*[jnp.asarray(a if a.dtype == bool else a.astype(jnp.dtype(dtype)))
                     for a in arrays])


def take(targets: Targets, index) -> Targets:
    """Members `index` (host integer array) of a Targets batch (gathered on the host: a device
    gather compiles a program per shape)."""
    index = np.asarray(index)
    return Targets(*[jnp.asarray(np.asarray(a)[index]) for a in targets])


def rd_upper(profile) -> float:
    """The largest admissible R_d: d_s, and (datum bed) below the depth, so that the zone lies
    under the surface; with the crest datum the zone always does (the model is H + R_d deep)."""
    if profile.datum.crest:
        return float(profile.sphere_diameter)
    return float(min(profile.sphere_diameter, 0.999 * profile.depth))


def max_model_depth(profiles) -> float:
    """The deepest model any R_d in (0, rd_upper] gives these profiles [m] (what a lattice
    column's rows and a 2D batch's grid must hold)."""
    return max(float(p.datum.model_depth(p.depth, rd_upper(p))) for p in profiles)


def column_depth(profiles) -> float:
    """ColumnConfig.max_depth for these profiles: the deepest model any admissible R_d gives
    them, bucketed (0.1 m, else rounded up to 25 mm: one compiled size for the flume tests in
    either datum, whichever of them are calibrated)."""
    from jaxsph.runner import column_depth_bucket

    return column_depth_bucket(max_model_depth(profiles))


def _pad(n: int, bucket: int) -> int:
    return int(np.ceil(n / bucket) * bucket)


def pad_batch(rd, targets: Targets, bucket: int):
    """rd and targets padded with copies of the last member to a multiple of `bucket`."""
    b = len(rd)
    index = np.minimum(np.arange(_pad(b, bucket)), b - 1)
    return np.asarray(rd, float)[index], take(targets, index)


def unpad(ev: Evaluation, b: int) -> Evaluation:
    return Evaluation(objective=ev.objective[:b], grad=ev.grad[:b],
                      metrics={k: v[:b] for k, v in ev.metrics.items()},
                      u_model=ev.u_model[:b], ok=ev.ok[:b])


def member_metrics(t: Targets, u_model, u_bulk_model):
    """losses.profile_errors + bulk error + U_model, U_data for one member (or a batch)."""
    m = losses.profile_errors(t.z, t.u, u_model, mask=t.mask, depth=t.depth)
    m["bulk_error"] = losses.bulk_error(u_bulk_model, t.bulk)
    m["U_model"] = u_bulk_model
    m["U_data"] = t.bulk
    return m


@jax.jit
def scored(t: Targets, u_model, u_bulk_model, weights):
    """(member_metrics, losses.objective) of a batch of model profiles, in one compiled program
    (on the host's arrays, eager jax.numpy would compile a small program for every operation
    and shape: about 150 of them, 5 s, in a one-test 2D calibration)."""
    m = member_metrics(t, u_model, u_bulk_model)
    return m, losses.objective(m, weights)


@jax.jit
def comparable_bulk(t: Targets, u_above, u_model):
    """`Targets.comparable_bulk`, compiled (for host arrays; see `scored`)."""
    return t.comparable_bulk(u_above, u_model)


@functools.partial(jax.jit, static_argnames=("cfg", "gradient"))
def _column_batch(rd, targets: Targets, weights, dp, drag_on, cfg: ColumnConfig,
                  gradient: bool = True):
    """vmap over members of value_and_grad of the objective through the steady column (or, with
    gradient=False, of the objective alone: a program compiled in a third of the time, about 3
    s against 8 on this CPU); d_p and the drag switch traced, cfg the compiled part
    (`columns.common.split_static`), so that columns differing only in d_p (a resolution ladder
    with one row count) share one program."""

    def one(rd, t):
        def obj(rd):
            depth = t.model_depth(rd)
            params = make_params(rd=rd, slope=t.slope, depth=depth, length=4.0 * depth,
                                 mass=1.0, sphere_diameter=t.sphere_diameter,
                                 dtype=t.depth.dtype)
            prof = split_profile(params, dp, drag_on, cfg)
            u_model = interpolate(prof, t.z + t.shift(rd))
            bulk = t.model_bulk(rd, depth_mean_velocity(prof), prof.z, prof.u, u_model)
            m = member_metrics(t, u_model, bulk)
            m["H_model"] = depth
            return losses.objective(m, weights), (m, u_model, prof.converged)

        if not gradient:
            value, (m, u_model, ok) = obj(rd)
            return value, jnp.full_like(value, jnp.nan), m, u_model, ok
        (value, (m, u_model, ok)), g = jax.value_and_grad(obj, has_aux=True)(rd)
        return value, g, m, u_model, ok

    return jax.vmap(one)(rd, targets)


@dataclasses.dataclass(frozen=True)
class ColumnModel:
    """A reduced 1D column (continuum or SPH lattice) as a calibration model.

    Attributes:
      cfg: the column's static `ColumnConfig` (its max_depth must hold the deepest test).
      bucket: batches are padded to a multiple of this many members and evaluated in pieces of
        this size (one compiled program for any batch).
      sweep_points: R_d values per test in each sweep stage.
    """

    cfg: ColumnConfig = ColumnConfig(model="lattice", dp=0.002, max_depth=0.1)
    bucket: int = 12
    sweep_points: int = 12

    @property
    def name(self) -> str:
        return self.cfg.model

    @property
    def differentiable(self) -> bool:
        return True

    def check(self, profiles):
        """Eager checks of the channels (before anything compiles); raises ValueError."""
        check_rows(profiles, self.cfg.dp)
        for p in profiles:
            deepest = max_model_depth([p])
            rows = row_count(deepest, self.cfg.dp)
            if self.cfg.model == "lattice" and rows > self.cfg.rows:
                raise ValueError(f"{p.test_id}: the model's depth up to {deepest:.4g} m needs"
                                 f" {rows} lattice rows at d_p = {self.cfg.dp} m, more than the"
                                 f" {self.cfg.rows} held; raise ColumnConfig.max_depth to >="
                                 f" {deepest:.4g}")

    def evaluate(self, rd, targets: Targets, weights, gradient: bool = False) -> Evaluation:
        """Objective and metrics of B members at R_d = rd [B] (vmapped calls of `bucket`
        members), and with gradient=True d objective / d R_d (else NaN).

        The gradient's program is its own (a sweep and a grid need none, and their program
        compiles in a third of the time); a descent asks for it.
        """
        b = len(rd)
        rd_p, t_p = pad_batch(rd, targets, self.bucket)
        dtype = targets.depth.dtype
        static, dp, drag_on = split_static(self.cfg, dtype)
        # in pieces of `bucket` members: one compiled size, whatever the batch
        pieces = []
        for start in range(0, len(rd_p), self.bucket):
            index = np.arange(start, start + self.bucket)
            pieces.append(jax.tree.map(np.asarray, _column_batch(
                jnp.asarray(rd_p[index], dtype), take(t_p, index), jnp.asarray(weights, dtype),
                dp, drag_on, static, bool(gradient))))
        value, g, m, u_model, ok = jax.tree.map(lambda *a: np.concatenate(a), *pieces)
        ok = ok & np.isfinite(value)
        ev = Evaluation(objective=np.where(ok, value, np.inf), grad=np.where(ok, g, np.nan),
                        metrics=m, u_model=u_model, ok=ok)
        return unpad(ev, b)

    def profile(self, rd, profile):
        """(z, u) of the column at one R_d for a profile's channel (host numpy, for figures), z
        above the profile's datum."""
        depth = float(profile.datum.model_depth(profile.depth, rd))
        params = make_params(rd=rd, slope=profile.slope, depth=depth, length=4.0 * depth,
                             mass=1.0, sphere_diameter=profile.sphere_diameter)
        prof = steady_profile(params, self.cfg)
        mask = np.asarray(prof.mask)
        shift = float(profile.datum.shift(rd))
        return np.asarray(prof.z)[mask] - shift, np.asarray(prof.u)[mask]


def check_rows(profiles, dp: float):
    """Raises ValueError if d_p leaves fewer than MIN_ROWS particle rows over the shallowest
    model any admissible R_d gives (the model's depth, from its zero-velocity plane)."""
    for p in profiles:
        shallow = float(p.datum.model_depth(p.depth, 0.0)) if p.datum.crest else p.depth
        rows = row_count(shallow, dp)
        if rows < MIN_ROWS:
            raise ValueError(f"d_p = {dp} m gives {rows} rows over the model's depth"
                             f" {shallow:.4g} m ({p.test_id}); at least {MIN_ROWS} are needed, so"
                             f" use --dp <= {shallow / MIN_ROWS:.4g}")


def synthesise(model, rd: float, like, *, name: str | None = None):
    """A twin reference: the model's own profile at R_d = rd, sampled at the elevations of the
    profile `like` (its channel too), with the model's bulk velocity as U. For tests of the
    calibration: calibrating against it must give rd back."""
    from calibration.data import synthetic_profile

    ev = model.evaluate(np.array([rd]), make_targets([like]), losses.loss_weights("mae"))
    if not bool(ev.ok[0]):
        raise RuntimeError(f"the {model.name} model failed at R_d = {rd} m; no twin to make")
    prof = synthetic_profile(like.z, ev.u_model[0][: len(like.z)], depth=like.depth,
                             slope=like.slope, sphere_diameter=like.sphere_diameter,
                             test_id=name or f"twin-{model.name}-{rd:g}",
                             reference=f"synthetic: {model.name} at R_d = {rd:g} m",
                             datum=like.datum)
    return dataclasses.replace(prof, bulk_velocity=float(ev.metrics["U_model"][0]),
                               measured_bulk=like.measured_bulk)
