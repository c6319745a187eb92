"""Running an ensemble: every bucket from its start or its checkpoint to the end, and the
result gathered.

**Checkpoints.** With a `workdir`, each bucket's carry and time series go to
`workdir/bucket_<b>.h5` every `checkpoint_every` wall seconds and at its end; a rerun with the
same inputs skips finished buckets and resumes an unfinished one from its checkpoint.

**Failures.** A member that becomes unstable stops (its status bits say why, with the step and
time) and is excluded from the ensemble means; the other members go on.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax.numpy as jnp
import numpy as np

from calibration.ensemble.asymptote import _drift, asymptote
from calibration.ensemble.buckets import (
    best_cuts,
    bucket_batch,
    bucket_directions,
    channel_particles,
    padding_waste,
)
from calibration.ensemble.observe import (
    ROW_ACCUM,
    RowObserver,
    member_bulk,
    member_bulk_tangent,
)
from calibration.ensemble.result import EnsembleResult
from calibration.ensemble.settings import (
    DEFAULT_SETTINGS,
    MACH_FACTOR,
    SOUND_SPEED_FLOOR,
    EnsembleSettings,
    normal_gravity_of,
)
from jaxsph import distributed, io, row_count, status, tangents
from jaxsph.diagnostics import depth_mean_velocity
from jaxsph.runner import json_roundtrip
from jaxsph.simulate import simulate

# a relaxed tangent's chunks (`jaxsph.tangents.relax`) at most this fraction of its relax_time:
# 0.1 s at the default 0.25 s, as measured (benchmarks/tangent_convergence.py)
RELAX_CHUNK = 0.4


# The neighbour search's sizes a bucket starts with (Config: particles one grid column may give a
# particle; neighbours a particle may list). Config's defaults (20, 24) fit the lattice the
# members start from, but not the arrangement their flow takes within the first second: every
# bucket of the twelve tests at 4 mm grew to 28-29 and 29 (then compiling its chunk again). A
# bucket starts with these, or with what an earlier bucket of its ensemble grew to; growth
# still guards against more.
START_SIZES = {"cell_capacity": 30, "max_neighbors": 30}

# (units, meaning) of a bucket checkpoint's datasets beyond the loop carry's (`jaxsph.io`)
DESCRIBED = {
    **ROW_ACCUM,
    "series/t": ("s", "simulated time at the end of each chunk (the bucket's slowest member)"),
    "series/u": ("m/s", "instantaneous mean streamwise velocity of all fluid particles of each"
                        " member at the end of each chunk: the mean over the whole model depth"
                        " (not U above the datum, which `member_bulk` takes from the rows);"
                        " [chunks, members], for the drift and the asymptote's fit"),
    "series/du": ("1/s", "forward-mode derivative d(series/u)/dR_d of each member (a run with"
                         " tangents); [chunks, members]"),
}

def _inputs(specs, settings, sphere_diameter, group) -> dict:
    return json_roundtrip({"specs": [specs[i].inputs() for i in group],
                           "settings": dataclasses.asdict(settings),
                           "sphere_diameter": sphere_diameter})


def run_ensemble(specs, settings: EnsembleSettings = DEFAULT_SETTINGS, *,
                 sphere_diameter: float = 0.024, workdir: str | None = None,
                 log=print, label: str = "stage", tangent: bool = False,
                 tangent_options: dict | None = None) -> EnsembleResult:
    """Runs every channel of `specs` (ChannelSpec, each with its R_d) as `settings.members`
    realisations, bucketed by size, and returns their averages (module docstring).

    Args:
      specs: the channels.
      settings: how (EnsembleSettings).
      sphere_diameter: d_s [m] of every channel.
      workdir: folder for the buckets' checkpoints (None: none kept).
      log: called with one progress line per host check interval (None: silent).
      label: names the stage in the progress lines.
      tangent: also carry each member's forward-mode derivative with respect to R_d through the
        whole run (`jaxsph.tangents`; the scene's own derivative included: the crest datum's
        depth, the column start); the result's `dbulk`, `dseries` and `daccum` hold it.
      tangent_options: `simulate`'s time_step and positions for the tangent, and "start":
        "scene" (default: the tangent starts as the scene's derivative, the column start's
        dU/dR_d included) or "geometry" (its velocities' tangent starts at zero: a test of
        whether the tangent relaxes to its own steady value).
    """
    settings.check()
    s = settings
    members = s.members
    sizes = [channel_particles(sp, s) for sp in specs]
    groups = best_cuts(sizes, s.buckets)
    waste = padding_waste(sizes, groups)
    n_rows = max(row_count(sp.model_depth, s.dp) for sp in specs) + 1
    observer = RowObserver(n_bins=n_rows, dp=s.dp, offset=0.5 if s.config().noslip else 0.0,
                           window=s.window)
    nspec = len(specs)
    bulk = np.full((nspec, members), np.nan)
    drift = np.full((nspec, members), np.nan)
    flags = np.zeros((nspec, members), np.int64)
    fail_time = np.full((nspec, members), np.nan)
    accum, series = [None] * nspec, [None] * nspec
    c0 = np.full(nspec, np.nan)
    steps = np.zeros((nspec, members), np.int64)
    corr = np.zeros((nspec, members))
    corr_err = np.full((nspec, members), np.nan)
    dbulk = np.full((nspec, members), np.nan) if tangent else None
    dseries = [None] * nspec if tangent else None
    daccum = [None] * nspec if tangent else None
    cpu0, wall0 = time.process_time(), time.perf_counter()
    if workdir is not None:
        os.makedirs(workdir, exist_ok=True)
    say = log or (lambda *a: None)
    say(f"{label}: {nspec} channels x {members} members in {len(groups)} buckets"
        f" ({', '.join(str(len(g) * members) for g in groups)} members; padding waste"
        f" {100 * waste:.1f} %), {s.duration:g} s each at d_p = {s.dp:g} m")
    grown = dict(START_SIZES)  # what the buckets' lists have needed so far
    for b, group in enumerate(groups):
        out = _run_bucket(b, group, specs, s, observer, sphere_diameter, workdir, say, label,
                          len(groups), tangent, tangent_options or {}, grown)
        grown = {k: max(v, out["sizes"][k]) for k, v in grown.items()}
        for j, i in enumerate(group):
            sl = slice(j * members, (j + 1) * members)
            acc = {k: np.asarray(v)[sl] for k, v in out["accum"].items()}
            accum[i] = acc
            bulk[i] = [member_bulk(specs[i], {k: v[m] for k, v in acc.items()})
                       for m in range(members)]
            flags[i] = out["flags"][sl]
            fail_time[i] = out["fail_time"][sl]
            t, u = out["t"], out["u"][:, sl]
            series[i] = {"t": t, "u": u}
            drift[i] = _drift(t, u, s.window)
            c0[i] = out["sound_speed"]
            steps[i] = out["steps"][sl]
            if s.asymptote:
                for m in range(members):
                    corr[i, m], corr_err[i, m], _ = asymptote(t, u[:, m], s.window)
            bulk[i] = bulk[i] * (1.0 + corr[i])
            bulk[i] = np.where((flags[i] & status.UNSTABLE) != 0, np.nan, bulk[i])
            if tangent:
                dacc = {k: np.asarray(v)[sl, 0] for k, v in out["daccum"].items()}
                daccum[i] = dacc
                dseries[i] = out["du"][:, sl]
                dbulk[i] = [member_bulk_tangent(specs[i], {k: v[m] for k, v in acc.items()},
                                                {k: v[m] for k, v in dacc.items()})
                            for m in range(members)]
                dbulk[i] = np.where(np.isfinite(bulk[i]), dbulk[i] * (1.0 + corr[i]), np.nan)
    return EnsembleResult(specs=list(specs), settings=s, bulk=bulk, drift=drift, flags=flags,
                          fail_time=fail_time, accum=accum, series=series,
                          wall=time.perf_counter() - wall0, cpu=time.process_time() - cpu0,
                          padding=waste, particles=sizes, sound_speed=c0, steps=steps,
                          asymptote=corr, asymptote_err=corr_err, dbulk=dbulk, dseries=dseries,
                          daccum=daccum)


def _run_bucket(b, group, specs, s, observer, sphere_diameter, workdir, say, label, n_buckets,
                tangent=False, tangent_options=None, sizes=None):
    """One bucket's batch from its start or its checkpoint, to the end of the run; `sizes`: the
    neighbour search's sizes to start with (Config fields, at least; `START_SIZES`)."""
    inputs = _inputs(specs, s, sphere_diameter, group)
    if tangent:  # (only when on: checkpoints of plain runs keep their inputs)
        inputs["tangent"] = {"names": ["rd"], **(tangent_options or {})}
    path = None if workdir is None else os.path.join(workdir, f"bucket_{b}.h5")
    batch = bucket_batch(group, specs, s, sphere_diameter)
    if sizes:
        batch = dataclasses.replace(batch, cfg=batch.cfg.replace(
            **{k: max(v, getattr(batch.cfg, k)) for k, v in sizes.items()}))
    size = batch.size
    c0 = batch.cfg.sound_speed
    options = dict(tangent_options or {})
    start = options.pop("start", "scene")
    if start not in ("scene", "geometry"):
        raise ValueError(f"unknown tangent start {start!r}; expected scene or geometry")
    dirs = bucket_directions(group, specs, s, c0, sphere_diameter) if tangent else None
    if dirs is not None and start == "geometry":
        dirs = dirs._replace(state=dirs.state._replace(vel=jnp.zeros_like(dirs.state.vel)))
    tan0 = None
    say(f"{label}: bucket {b + 1}/{n_buckets}: c_0 = {c0:.3g} m/s"
        + (f" (max({SOUND_SPEED_FLOOR:g} m/s, {MACH_FACTOR:g} u_max) of its channels)"
           if s.sound_speed is None else "")
        + f", bed-normal gravity x {normal_gravity_of(c0, s):.3g}")
    carry, t0, steps0 = None, 0.0, 0
    log = {"t": [], "u": []}
    if tangent:
        log["du"] = []
    if path is not None and os.path.exists(path):
        ck = io.read_checkpoint(path)
        if ck["inputs"] != inputs:
            raise ValueError(f"{path!r} holds runs with other inputs (channels, R_d or settings);"
                             " remove it, or resume with the same options")
        t_done = np.asarray(ck["time"], float)
        log = {"t": list(np.asarray(ck["series"].get("t", []))),
               "u": list(np.asarray(ck["series"].get("u", np.zeros((0, size)))))}
        if tangent:
            log["du"] = list(np.asarray(ck["series"].get("du", np.zeros((0, size)))))
            tan0 = io.tangent_from_dict(ck["tangent"], s.jnp_dtype)
        carry = io.carry_from_dict(ck["carry"], s.jnp_dtype)
        kept = {k: v for k, v in ck["config"].items()
                if k in ("cell_capacity", "max_neighbors", "rebuild_every", "skin", "capacity",
                         "ghost_capacity")}
        batch = dataclasses.replace(batch, cfg=batch.cfg.replace(**kept))
        if np.all(t_done >= s.duration - 1e-9):
            say(f"{label}: bucket {b + 1}/{n_buckets} already finished in {path}")
            return _bucket_out(carry, ck["flags"], np.full(size, np.nan), log, ck["steps"],
                               batch.cfg, tan0)
        t0, steps0 = t_done, np.asarray(ck["steps"])
        say(f"{label}: bucket {b + 1}/{n_buckets} resumed at t = {float(np.min(t0)):.2f} s")
    last_ck, wall0 = [time.perf_counter()], time.perf_counter()
    last_say = [-np.inf]

    def on_chunk(info):
        c = info["carry"]
        u = np.asarray(depth_mean_velocity(c.state, c.tags))
        t = np.asarray(info["time"], float)
        log["t"].append(float(t.min()))
        log["u"].append(u)
        if tangent:
            log["du"].append(_mean_velocity_tangent(info["tangent"], c.tags))
        now = time.perf_counter()
        if now - last_say[0] > 60.0 or t.min() >= s.duration - 1e-9:
            last_say[0] = now
            bad = int(np.sum((np.asarray(info["flags"]) & status.UNSTABLE) != 0))
            say(f"{label}: bucket {b + 1}/{n_buckets} ({size} members) t = {t.min():6.2f} /"
                f" {s.duration:g} s, wall {now - wall0:6.0f} s, U = {u.min():.4f} .."
                f" {u.max():.4f} m/s" + (f", {bad} unstable" if bad else ""))
        if path is not None and now - last_ck[0] > s.checkpoint_every:
            _save(path, c, info["time"], info["steps"] + steps0, info["flags"], info["cfg"],
                  inputs, log, info["tangent"])
            last_ck[0] = now

    dt_est = s.cfl * 1.2 * s.dp / (batch.cfg.sound_speed + 1.0)
    chunk = min(s.chunk, s.window / 5)  # at least five points of U(t) in each window
    if tangent and options.get("positions") == "relaxed":  # (relaxed between chunks)
        chunk = min(chunk, RELAX_CHUNK * options.get("relax_time", tangents.RELAX_TIME))
    blocks = max(1, int(round(chunk / dt_est / batch.cfg.shepard_every)))
    res = simulate(batch, duration=s.duration, observer=observer, callback=on_chunk,
                   carry=carry, time_offset=t0, t_end=s.duration, blocks_per_chunk=blocks,
                   tangent=dirs, tangent_carry=tan0, **options)
    from jaxsph.runner import _final_carry

    final = _final_carry(res)
    if path is not None:
        _save(path, final, res.time, res.steps + steps0, res.flags, res.cfg, inputs, log,
              res.tangent)
        distributed.barrier("bucket checkpoint written")  # (before any process reads it back)
    return _bucket_out(final, res.flags, res.fail_time, log, res.steps + steps0, res.cfg,
                       res.tangent)


def _mean_velocity_tangent(tan, tags) -> np.ndarray:
    """[members] d(mean fluid velocity)/dR_d of a batch's tangent (its first direction): the
    mean is linear, so it is `depth_mean_velocity` of the tangent's velocities."""
    return np.asarray(depth_mean_velocity(tan.state._replace(vel=tan.state.vel[:, 0]), tags))


def _save(path, carry, t, steps, flags, cfg, inputs, log, tangent=None):
    """A bucket's checkpoint: its carry, times, steps, status, configuration and U(t) (and the
    tangent, with its history, in a tangent run). Written once: by process 0 of a
    multi-process run (`jaxsph.distributed`; every process holds the whole batch)."""
    if not distributed.is_main():
        return
    io.write_checkpoint(path, carry=carry, time=t, steps=steps, flags=flags, cfg=cfg,
                        inputs=inputs, tangent=tangent,
                        series={k: np.asarray(v) for k, v in log.items()}, described=DESCRIBED)


def _bucket_out(carry, flags, fail_time, log, steps, cfg, tangent=None):
    acc = carry.accum
    out = {"steps": np.asarray(steps, np.int64), "sound_speed": float(cfg.sound_speed),
           "sizes": {k: int(getattr(cfg, k)) for k in START_SIZES},
           "accum": {k: np.asarray(v) for k, v in acc.items()},
           "flags": np.asarray(flags, np.int64), "fail_time": np.asarray(fail_time, float),
           "t": np.asarray(log["t"], float), "u": np.asarray(log["u"], float)}
    if tangent is not None:
        out["daccum"] = {k: np.asarray(v) for k, v in tangent.accum.items()}
        out["du"] = np.asarray(log["du"], float)
    return out
