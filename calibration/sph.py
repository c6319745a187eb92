"""The 2D particle solver as a short, differentiable calibration model (`SphModel`).

This is the library's model of short 2D rollouts with gradients through the particle solver
(`fit.sweep` and `fit.descend` take it like a column model). It does not calibrate a steady 2D
flow: its spin-up is a fraction of a second from the column start, a transient. The 2D
calibration of `jaxsph calibrate --model sph` is calibration/calibrate2d.py (ensembles of
8 s runs corrected to their asymptote, calibration/ensemble/), whose runs are far longer than
any rollout the gradient is verified for (below).

The 2D objective of a member at R_d is one fixed procedure, so that a sweep and a descent
minimise the same function of R_d:

1. start every channel from its steady SPH lattice column at that R_d (`init="column"`), which is
   close to the 2D flow, so that little spin-up is needed;
2. spin up without gradient for `spinup_rollouts` rollouts (step 3's program, loss dropped: the
   fewest covering `spinup` seconds); all members of the batch, tests x R_d values, padded to
   one size by `jaxsph.batch.stack`, run as one vmapped batch;
3. roll out `rollout_chunks` chunks of 30 steps (`jaxsph.make_chunk`, about `average` seconds) in
   one `lax.scan`, averaging u and z per particle row (`RowObserver`); interpolate the rows'
   profile to the reference elevations and take the loss.

Gradient (`evaluate(..., gradient=True)`): the total derivative of that procedure with respect
to R_d. R_d enters a member three ways: through `Params` (the drag zone, which every step reads),
through the targets (in the crest datum the data's z and H sit R_d - offset above the
zero-velocity plane) and through the scene it starts from (in the crest datum the model is
D = H + R_d deep, so R_d moves every particle row, the masses, the densities and the surface; in
both datums the column start's velocities depend on R_d). Reverse mode, each chunk under
`jax.checkpoint`, gives d(loss)/d(R_d, Params, start state) of the loss's rollout, and the same
program carries d(loss)/d(state) back through each spin-up rollout in turn; that is contracted
with the scene's own d(Params, State)/dR_d (`directions`: central differences of the builder, as
the forward-mode tangents take them, `jaxsph.tangents`). Measured (S004H40, 4 mm, crest datum,
bulk loss, spinup and average 0.01 s, R_d = 12 mm): 7.70 against 8.00 for central differences of
the objective at +-0.2 mm, 7.58 for the lattice column; bed datum 10.96, 11.41 and 10.81. Held
fixed, as by the tangents: the CFL step (`integrate.make_step`'s frozen_dt), the neighbour lists
and the row bins. Before, the scene was held (the gradient with respect to `Params` and the
targets alone); in the crest datum that is the wrong sign (-3.21 where the column's is +3.77 at
the twin test's start), since the targets' shift then raises U while the deeper model that
undoes it is left out. Each evaluation also gives the lattice column's exact implicit gradient at
the same R_d (`metrics["grad_column"]`), and `gradient_reliability` flags a test whose descent is
not trustworthy (non-finite gradients, a run that became unstable, a first gradient whose sign
disagrees with the column's, or a loss that did not decrease); `fit.descend` then falls back to
the sweep for that test and says so.

Horizon (`RELIABLE_ROLLOUT_STEPS`): a particle flow is chaotic, so through a long enough rollout
the reverse-mode gradient stops being the slope of the loss (its tangent dynamics grow, and the
loss stops being smooth at small eps), and no sign or descent check made along the way can tell.
The rollout gradient is trusted only up to the longest rollout on which it was checked against
finite differences (benchmarks/gradient_horizon.py). A model whose differentiated steps (the
spin-up's and the loss's rollouts, `differentiated_steps`) are more than that is refused before
any rollout runs (`gradient_precheck`, called by `fit.descend`; `gradient_reliability` says the
same of a finished path), and every test goes to the sweep of the same 2D objective. The default
(4 rollouts of about 270 steps at d_p = 4 mm) lies far inside; the rule bites for a spin-up and
averaging window beyond about 2 s together.
(Choice: the sweep, not a descent on the lattice column's implicit gradient. The column's
gradient is the gradient of a different function, the column's own loss, whose minimum lies
elsewhere wherever the 2D equilibrium departs from the column's, which at d_p = 4 mm it does by
about 40 % (README, spin-up); only its sign is a usable check. The sweep minimises the 2D
objective itself, at the cost of three vmapped forward batches of `bucket` members per test.)
"""

from __future__ import annotations

import dataclasses
import functools
import types

import jax
import jax.numpy as jnp
import numpy as np

from calibration import losses
from calibration.ensemble import RowObserver, rows_at
from calibration.models import (
    ColumnModel,
    Evaluation,
    Targets,
    check_rows,
    member_metrics,
    pad_batch,
    unpad,
)
from jaxsph import grow, init_carry, make_chunk, row_count, status
from jaxsph.batch import over_members, stack
from jaxsph.columns import ColumnConfig
from jaxsph.runner import ChannelSpec, build_scenes
from jaxsph.scenes import periodic_length

SHEPARD_EVERY = 30  # steps per chunk of the differentiated rollout (Config.shepard_every)

# The longest differentiated rollout whose reverse-mode gradient d L / d R_d has been checked
# against central finite differences of the same loss (a time-averaged depth-mean velocity) and
# found to agree to 10 %, with the differences at eps 1e-6 and 1e-5 m agreeing to 10 % among
# themselves, at every measured length up to it. Measured, not tuned:
#   python benchmarks/gradient_horizon.py --steps 10,30,100,300,1000,3000,10000,30000
# (S004H40, d_p = 4 mm, 520 particles, float64, lattice-column start, R_d = 11 mm; 26 min on the
# 2-core CPU), benchmarks/results/gradient_horizon.csv: |AD - FD| / |FD| = 2e-8 up to 3000 steps,
# 4e-7 at 9990, 8e-5 at 30000 (about 2.2 s simulated), each below the FD spread (2e-6 .. 2.5e-4),
# and the gradient's norm grows smoothly (0.0036 to 5.9 1/s, towards the column's steady 17 1/s)
# with no sign of exponential blow-up. No length failed, so this is a lower bound of the horizon,
# not the horizon itself: between 1e4 and 3e4 steps the difference grows e-fold every ~4000
# steps (chaotic amplification of round-off in the FD runs), so extrapolated, FD at eps 1e-6
# would stop being a check near 6e4 steps. Rollouts longer than this are unverified, so they
# are not trusted.
RELIABLE_ROLLOUT_STEPS = 30000
HORIZON_SOURCE = "benchmarks/gradient_horizon.py, benchmarks/results/gradient_horizon.csv"


def rollout_horizon_reason(steps: int) -> str | None:
    """Why a differentiated rollout of `steps` steps gives no usable gradient, or None."""
    if steps <= RELIABLE_ROLLOUT_STEPS:
        return None
    return (f"the differentiated run of {steps} steps (spin-up and loss rollouts) is longer"
            f" than the"
            f" {RELIABLE_ROLLOUT_STEPS} steps up to which gradients through the particle solver"
            f" were found to match finite differences ({HORIZON_SOURCE})")


@functools.lru_cache(maxsize=16)
def _rollout_program(cfg, n_chunks: int, observer: RowObserver, batched: bool, grad: bool):
    """jit of one rollout's loss (module docstring), or of the reverse-mode derivatives of
    loss_weight x loss + <cotangent, final state>; vmapped for a batch.

    Forward: (rd, state, tags, params, targets, weights) -> (value, aux), aux = (metrics,
    u_model, (flags, max_count, max_cell), (final state, final tags)); it also serves the
    spin-up. Gradient: the same arguments and (loss_weight, cotangent of the final State) ->
    ((value, aux), (d/d rd, d/d state, d/d params)); with loss_weight 1 and a zero cotangent
    that is the rollout's loss and its derivatives, with loss_weight 0 and the next segment's
    d/d state it carries a derivative back through a spin-up segment (one program for both).
    """
    chunk = make_chunk(cfg, 1, observer)

    def value(rd, state, tags, params, t: Targets, weights):
        params = params._replace(rd=rd)
        carry = init_carry(state, tags, params, 1e9, observer=observer)

        def step(c, _):
            return chunk(c, params), None

        carry, _ = jax.lax.scan(jax.checkpoint(step) if grad else step, carry, None,
                                length=n_chunks)
        u_model, mean_u, z_rows, u_rows = rows_at(t.z + t.shift(rd), carry.accum, nodes=True)
        m = member_metrics(t, u_model, t.model_bulk(rd, mean_u, z_rows, u_rows, u_model))
        sizes = (carry.flags, carry.max_count, carry.max_cell)
        return losses.objective(m, weights), (m, u_model, sizes, (carry.state, carry.tags))

    if grad:
        def chained(rd, state, tags, params, t, weights, loss_weight, cotangent):
            obj, aux = value(rd, state, tags, params, t, weights)
            final = aux[3][0]
            inner = sum(jnp.vdot(a, b) for a, b in zip(final, cotangent, strict=True))
            return loss_weight * obj + inner, aux[:3] + (None,)

        f = jax.value_and_grad(chained, argnums=(0, 1, 3), has_aux=True)
        axes = (0, 0, 0, 0, 0, None, None, 0)
    else:
        f, axes = value, (0, 0, 0, 0, 0, None)
    if batched:
        f = over_members(f, in_axes=axes)
    return jax.jit(f)


@dataclasses.dataclass(frozen=True)
class SphModel:
    """The 2D particle solver as a calibration model (module docstring).

    Attributes:
      dp: particle spacing d_p [m] (0.004: the coarse CPU setting).
      spinup: simulated time from the column start before the loss is taken, at least [s].
      average: averaging window of the loss, about [s] (it sets `rollout_chunks`).
      turbulence: eddy-viscosity model.
      dtype: "float32" or "float64" arrays of the particle runs.
      bucket: sweep batches are padded to a multiple of this many members (one compiled
        program for all the stages of a sweep).
      gradient_bucket: the same for the differentiated rollouts of a descent (1: no padding; a
        descent has its own compiled program anyway, and each padded member costs a rollout).
      cfl, sound_speed: the particle solver's Courant number and c_0 [m/s].
      scheme: the 2D scheme (`jaxsph.Config.scheme`): "consistent" (default) or "k17".
      columns: the periodic channel's length in particle columns (None: 4 H, as `jaxsph run`).
    """

    dp: float = 0.004
    spinup: float = 0.05
    average: float = 0.02
    turbulence: str = "mixing-length"
    dtype: str = "float32"
    bucket: int = 6
    gradient_bucket: int = 1
    cfl: float = 0.25
    sound_speed: float = 16.0
    scheme: str = "consistent"
    columns: int | None = None

    name = "sph"
    differentiable = True

    @property
    def rollout_steps(self) -> int:
        """Steps of one rollout: `rollout_chunks` x 30."""
        return self.rollout_chunks * SHEPARD_EVERY

    @property
    def differentiated_steps(self) -> int:
        """Steps the gradient is carried through: the spin-up's rollouts and the loss's."""
        return (self.spinup_rollouts + 1) * self.rollout_steps

    def gradient_precheck(self, profiles) -> list[str | None]:
        """Per test, before any rollout: None if a descent may be tried, else why not.

        Every test is refused when the differentiated steps are more than the measured horizon
        `RELIABLE_ROLLOUT_STEPS` (module docstring); `fit.descend` then sweeps instead.
        """
        return [rollout_horizon_reason(self.differentiated_steps)] * len(profiles)

    @property
    def sweep_points(self) -> int:
        """R_d values per test in a sweep stage: one bucket."""
        return self.bucket

    @property
    def rollout_chunks(self) -> int:
        """Chunks of 30 steps in the differentiated rollout: about `average` seconds at the CFL
        step h / (c_0 + 1 m/s) C, an upper bound on the flume tests' velocities."""
        dt = self.cfl * 1.2 * self.dp / (self.sound_speed + 1.0)
        return max(1, int(round(self.average / dt / SHEPARD_EVERY)))

    def _dtype(self):
        if self.dtype == "float32":
            return jnp.float32
        if self.dtype == "float64":
            return jnp.float64
        raise ValueError(f"unknown dtype {self.dtype!r}; expected 'float32' or 'float64'")

    def check(self, profiles):
        """Eager checks of the channels, before anything compiles; raises ValueError."""
        self._dtype()
        if self.spinup <= 0 or self.average <= 0:
            raise ValueError(f"spinup = {self.spinup} s and average = {self.average} s must be"
                             " positive")
        ds = {p.sphere_diameter for p in profiles}
        if len(ds) > 1:
            raise ValueError(f"the profiles of one 2D batch must share the sphere diameter; got"
                             f" {sorted(ds)} m. Calibrate them in separate runs")
        check_rows(profiles, self.dp)

    def column(self, depth_max: float) -> ColumnModel:
        """The lattice column of the same d_p and closure (the start, and the sign reference)."""
        cfg = ColumnConfig(model="lattice", dp=self.dp, turbulence=self.turbulence,
                           max_depth=max(0.1, float(depth_max)), scheme=self.scheme)
        return ColumnModel(cfg=cfg, bucket=self.bucket)

    def observer(self, rd, targets, cfg) -> RowObserver:
        depth = np.asarray(targets.model_depth(np.asarray(rd, float)))
        rows = max(row_count(float(d), self.dp) for d in np.atleast_1d(depth))
        return RowObserver(n_bins=rows + 1, dp=self.dp, offset=0.5 if cfg.noslip else 0.0)

    def _specs(self, rd, targets: Targets):
        t = jax.tree.map(np.asarray, targets)
        return [ChannelSpec(depth=float(h), slope=float(s), rd=float(r),
                            datum="crest" if g else "bed", datum_offset=float(o) if g else 0.0)
                for r, h, s, g, o in zip(rd, t.depth, t.slope, t.gain, t.offset, strict=True)]

    def _build(self, specs, sphere_diameter: float, dtype, **sizes):
        return build_scenes(specs, dp=self.dp, sphere_diameter=sphere_diameter, init="column",
                            turbulence=self.turbulence,
                            cfg_kw={"cfl": self.cfl, "sound_speed": self.sound_speed,
                                    "scheme": self.scheme},
                            dtype=dtype, columns=self.columns, **sizes)

    def scenes(self, rd, targets: Targets):
        """The batch's channels at their lattice-column starts (one `Scene` or a `Batch`)."""
        ds = float(np.asarray(targets.sphere_diameter)[0])
        scenes = self._build(self._specs(rd, targets), ds, self._dtype())
        return scenes[0] if len(scenes) == 1 else stack(scenes)

    def directions(self, rd, targets: Targets):
        """d(scene)/dR_d of every member (`jaxsph.tangents.directions`: central differences of
        the builder at R_d (1 +- step), each member rebuilt alone at its batch's sizes): in the
        crest datum R_d moves every row, the masses, the densities and the surface (D = H +
        R_d), in both datums it moves the column start's velocities. Stacked as the batch."""
        from jaxsph import tangents

        specs = self._specs(rd, targets)
        ds = float(np.asarray(targets.sphere_diameter)[0])
        sizes = {"length_max": max(periodic_length(s.depth, self.dp, columns=self.columns)
                                   for s in specs),
                 "depth_max": max(s.model_depth for s in specs)}
        dirs = []
        for sp in specs:
            def build(rd, dtype, sp=sp):
                return self._build([dataclasses.replace(sp, rd=rd)], ds, dtype, **sizes)[0]

            dirs.append(tangents.directions(build, {"rd": sp.rd}, dtype=self._dtype()))
        return dirs[0] if len(dirs) == 1 else tangents.stack_directions(dirs)

    @property
    def spinup_rollouts(self) -> int:
        """The spin-up in rollout lengths: the fewest whole rollouts covering `spinup` seconds
        (so that the spin-up reuses the forward rollout's compiled program)."""
        return max(1, int(np.ceil(self.spinup / self.average - 1e-9)))

    def _call(self, cfg, obs, batched, gradient, args):
        """One rollout from args' state; grows the capacity and reruns it after an overflow."""
        for _ in range(6):
            out = _rollout_program(cfg, self.rollout_chunks, obs, batched, gradient)(*args)
            (value, aux), g = out if gradient else (out, None)
            flags = np.atleast_1d(np.asarray(aux[2][0]))
            cap = int(np.bitwise_or.reduce(flags & status.CAPACITY))
            if not cap:
                return cfg, value, aux, g, flags
            sizes = aux[2]
            cfg = grow(cfg, types.SimpleNamespace(max_count=sizes[1], max_cell=sizes[2]), cap)
        raise RuntimeError(f"capacity still short after 6 regrowths: {status.describe(cap)}")

    def evaluate(self, rd, targets: Targets, weights, gradient: bool = False) -> Evaluation:
        """Objective (and, with gradient=True, its derivative) of B members at R_d = rd.

        Both ways evaluate the same function of R_d: `spinup_rollouts` forward rollouts from the
        column start, then one rollout whose loss is taken. The gradient is its total
        derivative (module docstring): reverse mode through the loss's rollout and back through
        each spin-up rollout (one program), contracted with the scene's own d(scene)/dR_d
        (`directions`); it costs about three forward rollouts per rollout and one compilation.
        """
        b = len(rd)
        rd, t = pad_batch(rd, targets, self.gradient_bucket if gradient else self.bucket)
        batched = len(rd) > 1
        scene = self.scenes(rd, t)
        obs = self.observer(rd, t, scene.cfg)
        dt = self._dtype()
        tt = Targets(*[a if a.dtype == bool else jnp.asarray(a, dt) for a in t])
        fixed = (jnp.asarray(rd if batched else rd[0], dt),)
        rest = (scene.params, tt if batched else _first(tt), jnp.asarray(weights, dt))
        state, tags, cfg = scene.state, scene.tags, scene.cfg
        flags_all = np.zeros(len(rd), np.int64)
        starts = []  # each spin-up rollout's start, for the derivative's way back
        for _ in range(self.spinup_rollouts):  # spin-up: forward only, the loss is dropped
            starts.append((state, tags))
            cfg, _, aux, _, flags = self._call(cfg, obs, batched, False,
                                               fixed + (state, tags) + rest)
            state, tags = aux[3]
            flags_all |= flags
        if gradient:
            zero = jax.tree.map(jnp.zeros_like, state)
            cfg, value, aux, g, flags = self._call(cfg, obs, batched, True, fixed + (
                state, tags) + rest + (jnp.asarray(1.0, dt), zero))
            g_rd, g_state, g_params = g
            for s0, tg0 in reversed(starts):  # d(loss)/d(segment's start), segment by segment
                cfg, _, _, (d_rd, g_state, d_params), _ = self._call(
                    cfg, obs, batched, True,
                    fixed + (s0, tg0) + rest + (jnp.asarray(0.0, dt), g_state))
                g_rd = g_rd + d_rd
                g_params = jax.tree.map(jnp.add, g_params, d_params)
            g = np.asarray(g_rd, float) + _contract(g_params, g_state,
                                                   self.directions(rd, t), batched)
        else:
            cfg, value, aux, g, flags = self._call(cfg, obs, batched, False,
                                                   fixed + (state, tags) + rest)
        m, u_model = aux[0], aux[1]
        flags = flags | flags_all
        if not batched:
            m = {k: jnp.atleast_1d(v) for k, v in m.items()}
            value, u_model = jnp.atleast_1d(value), jnp.atleast_2d(u_model)
            g = None if g is None else np.atleast_1d(g)
        m = dict(m)
        if gradient:
            ref = self.column(float(np.max(np.asarray(t.depth) + np.asarray(t.gain)
                                           * np.asarray(t.sphere_diameter))))
            m["grad_column"] = jnp.asarray(ref.evaluate(np.asarray(rd, float), t, weights,
                                                       gradient=True).grad)
        else:
            g = np.full(len(rd), np.nan)
        return unpad(self._evaluation(value, g, m, u_model, flags), b)

    def _evaluation(self, value, grad, m, u_model, flags):
        ok = ((np.asarray(flags) & status.UNSTABLE) == 0) & np.isfinite(np.asarray(value))
        metrics = {k: np.asarray(v, float) for k, v in m.items()}
        return Evaluation(objective=np.where(ok, np.asarray(value, float), np.inf),
                          grad=np.where(ok, np.asarray(grad, float), np.nan), metrics=metrics,
                          u_model=np.asarray(u_model, float), ok=ok)

    def gradient_reliability(self, path) -> list[str | None]:
        """Per test: None if its 2D descent can be trusted, else the reason (module docstring).

        Args:
          path: the descent's per-iteration arrays ([iterations, T]): rd, objective, grad,
            grad_column.
        """
        g = np.asarray(path["grad"], float)
        gc = np.asarray(path["grad_column"], float)
        obj = np.asarray(path["objective"], float)
        # (stand-ins that borrow this method for a fake model may have no rollout)
        steps = getattr(self, "differentiated_steps", None)
        horizon = None if steps is None else rollout_horizon_reason(steps)
        out = []
        for i in range(g.shape[1]):
            agree = np.mean(np.sign(g[:, i]) == np.sign(gc[:, i]))
            if horizon is not None:
                out.append(horizon)
            elif not np.all(np.isfinite(g[:, i])) or not np.all(np.isfinite(obj[:, i])):
                out.append("non-finite 2D gradient or loss (the run became unstable)")
            elif np.sign(g[0, i]) != np.sign(gc[0, i]):
                out.append(f"the first 2D rollout gradient ({g[0, i]:.3g}) has the opposite sign"
                           f" of the lattice column's implicit gradient ({gc[0, i]:.3g})")
            elif obj[-1, i] >= obj[0, i]:
                out.append(f"the 2D loss did not decrease ({obj[0, i]:.4g} -> {obj[-1, i]:.4g})")
            else:
                out.append(None)
            path.setdefault("sign_agreement", []).append(float(agree))
        return out


def _contract(g_params, g_state, dirs, batched: bool):
    """sum over each Params and State leaf of d(loss)/d(leaf) x d(leaf)/dR_d, per member
    (dirs: `tangents.Directions` of the one direction R_d, member axis first in a batch)."""
    total = 0.0
    for g, d in zip(jax.tree.leaves((g_params, g_state)),
                    jax.tree.leaves((dirs.params, dirs.state)), strict=True):
        g, d = np.asarray(g, np.float64), np.asarray(d, np.float64)
        g, d = (g, d[:, 0]) if batched else (g[None], d)  # (a single run: its one direction)
        if d.shape != g.shape:  # a capacity regrown since the scene: the new slots are empty
            d = np.pad(d, [(0, a - b) for a, b in zip(g.shape, d.shape, strict=True)])
        total = total + np.sum((g * d).reshape(len(g), -1), -1)
    return total if batched else float(total[0])


def _first(t: Targets) -> Targets:
    return Targets(*[a[0] for a in t])
