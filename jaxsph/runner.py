"""Running channel scenes end to end: build, initialise, simulate with diagnostics, checkpoint,
write the HDF5 file. The command line (`jaxsph run`) and notebooks both call `run_channels`.
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax.numpy as jnp
import numpy as np

from jaxsph import diagnostics, io, outputs, status
from jaxsph.batch import stack
from jaxsph.cases import SPHERE_DIAMETER, get_case
from jaxsph.datum import DEFAULT_DATUM, Datum, bulk_velocity, layer_share
from jaxsph.diagnostics import ProfileObserver
from jaxsph.progress import Progress
from jaxsph.scenes import channel, check_channel, check_columns, periodic_length
from jaxsph.simulate import simulate
from jaxsph.state import GRAVITY, row_count

INITS = ("rest", "log-law", "column")
ABOVE = "U_over_H_above_datum"  # the series of the U compared with the data (`outputs`)


@dataclasses.dataclass(frozen=True)
class ChannelSpec:
    """One channel to run: a flume test (test_id) or any depth and slope.

    depth is the stated H above the datum (`jaxsph.datum`: "crest", the default, or "bed" with
    `datum_offset` below the crests); the model is `model_depth` deep.
    """

    depth: float
    slope: float
    rd: float
    test_id: str | None = None
    bulk_velocity: float | None = None  # measured U, when known [m/s]
    datum: str = DEFAULT_DATUM
    datum_offset: float = 0.0

    def __post_init__(self):
        Datum(self.datum, self.datum_offset)  # a clear error for a bad datum

    @property
    def reference(self) -> Datum:
        return Datum(self.datum, self.datum_offset)

    @property
    def model_depth(self) -> float:
        """D = the model's depth above the zero-velocity plane [m]."""
        return float(self.reference.model_depth(self.depth, self.rd))

    def inputs(self) -> dict:
        """The spec as stored in a run's inputs. A bed-datum spec is written without the datum
        fields, as every run before the datum option was (so that their files still resume)."""
        d = dataclasses.asdict(self)
        if self.datum == "bed" and not self.datum_offset:
            d.pop("datum")
            d.pop("datum_offset")
        return d

    @classmethod
    def from_case(cls, test_id: str, rd: float | None = None, datum: Datum | None = None
                  ) -> ChannelSpec:
        c = get_case(test_id)
        datum = Datum.of(datum)
        return cls(depth=c.depth, slope=c.slope, rd=SPHERE_DIAMETER / 2 if rd is None else rd,
                   test_id=c.test_id, bulk_velocity=c.bulk_velocity, datum=datum.reference,
                   datum_offset=datum.offset)


def initial_velocity(spec: ChannelSpec, init: str, *, dp, sphere_diameter, turbulence,
                     scheme: str = "k17", near_bed: dict | None = None):
    """u(z) for the chosen start: None (rest), the log law, or the column model's steady profile:
    the SPH lattice column of the 2D run's `scheme` and near-bed discretisation (`near_bed`:
    wall, sps, drag_points; None: the scheme's), its exact 1D reduction.

    u(z) is a function of the model's z above the zero-velocity plane. The log-law start uses
    u* = sqrt(g D S0) over the model's depth D and, for a flume test, the k_s reconstructed from
    its measured bulk velocity over D; for any other channel k_s = d_s.
    """
    if init == "rest":
        return None
    depth = spec.model_depth
    if init == "log-law":
        u_star = float(np.sqrt(GRAVITY * depth * spec.slope))
        if spec.bulk_velocity is not None:
            ks = diagnostics.log_law_reconstruction(
                depth=depth, u_star=u_star, bulk_velocity=spec.bulk_velocity * spec.depth / depth)
        else:
            ks = sphere_diameter
        return lambda z: np.maximum(diagnostics.log_law(np.maximum(z, 1e-9), u_star, ks), 0.0)
    if init == "column":
        from jaxsph import columns  # the reduced models (issue 3)
        from jaxsph.state import make_params

        params = make_params(rd=spec.rd, slope=spec.slope, depth=depth, length=4 * depth,
                             mass=1.0, sphere_diameter=sphere_diameter)
        cfg = columns.ColumnConfig(model="lattice", dp=dp, turbulence=turbulence, scheme=scheme,
                                   max_depth=column_depth_bucket(depth), **(near_bed or {}))
        return columns.profile_for_scene(params, cfg)
    raise ValueError(f"unknown --init {init!r}; expected one of {INITS}")


BOUNDARIES = ("periodic", "inflow-outflow")


def build_scenes(specs, *, dp, sphere_diameter, init, turbulence, cfg_kw, dtype,
                 boundary: str = "periodic", length_over_h: float = 4.0,
                 columns: int | None = None, length_max: float | None = None,
                 depth_max: float | None = None):
    """The scenes of `specs` (periodic channels of length `length_over_h` x H, or `columns`
    particle columns long where given, or open channels), at the chosen initial velocity;
    periodic ones sized for the longest and deepest of them, or for length_max and depth_max
    [m] where given (a member rebuilt alone at another R_d keeps its batch's sizes)."""
    if not length_over_h > 0:
        raise ValueError(f"--length {length_over_h} must be a positive multiple of the depth"
                         " (e.g. 4: L = 4 H)")
    check_columns(columns)

    def length_of(s):
        return periodic_length(s.depth, dp, columns=columns, length_over_h=length_over_h)

    for s in specs:
        check_channel(depth=s.depth, slope=s.slope, rd=s.rd, dp=dp,
                      sphere_diameter=sphere_diameter, length=length_of(s), datum=s.reference)
    lmax = max([length_of(s) for s in specs] + [length_max or 0.0])
    hmax = max([s.model_depth for s in specs] + [depth_max or 0.0])
    if boundary not in BOUNDARIES:
        raise ValueError(f"unknown --boundary {boundary!r}; expected one of {BOUNDARIES}")
    scenes = []
    scheme, near_bed = lattice_of(cfg_kw, boundary)
    for s in specs:
        vel = initial_velocity(s, init, dp=dp, sphere_diameter=sphere_diameter,
                               turbulence=turbulence, scheme=scheme, near_bed=near_bed)
        if boundary == "inflow-outflow":
            from jaxsph.boundaries import open_channel

            if len(specs) > 1:
                raise ValueError("--boundary inflow-outflow runs one channel at a time; give a "
                                 "TEST_ID or --depth/--slope instead of --all")
            # (inputs without a scheme are open runs from before issue 15, all k17)
            scenes.append(open_channel(depth=s.depth, slope=s.slope, rd=s.rd, dp=dp,
                                       sphere_diameter=sphere_diameter, velocity=vel,
                                       turbulence=turbulence, dtype=dtype, datum=s.reference,
                                       **{"scheme": "k17", **cfg_kw}))
            continue
        scenes.append(channel(depth=s.depth, slope=s.slope, rd=s.rd, dp=dp,
                              sphere_diameter=sphere_diameter, velocity=vel,
                              length=length_of(s), length_max=lmax,
                              depth_max=hmax, turbulence=turbulence, dtype=dtype,
                              datum=s.reference, **cfg_kw))
    return scenes


def column_depth_bucket(depth: float) -> float:
    """A lattice column's max_depth for a model depth D: 0.1 m, or D rounded up to 25 mm, so that
    the deeper models of the crest datum share a few compiled sizes instead of one each."""
    return 0.1 if depth <= 0.1 else float(np.ceil(depth / 0.025 - 1e-9) * 0.025)


def lattice_of(cfg_kw: dict, boundary: str = "periodic") -> tuple[str, dict]:
    """(scheme, near-bed options) of the 2D runs that `cfg_kw` configures, for their lattice
    column start: the channel's default scheme is "consistent" (`scenes.channel`), the open
    channel's recorded one k17 where none is given (`build_scenes`)."""
    default = "consistent" if boundary == "periodic" else "k17"
    scheme = cfg_kw.get("scheme", default)
    near = {k: cfg_kw[k] for k in ("wall", "sps", "drag_points") if k in cfg_kw}
    if boundary != "periodic" and scheme == "consistent":  # (`boundaries.open_channel`'s)
        near = {"wall": "dummy", "sps": "divergence", "drag_points": 1, **near}
    return scheme, near


def run_channels(
    specs,
    *,
    dp: float = 0.004,
    duration: float = 2.0,
    average_from: float | None = None,
    sphere_diameter: float = SPHERE_DIAMETER,
    init: str = "log-law",
    turbulence: str = "mixing-length",
    boundary: str = "periodic",
    cfg_kw: dict | None = None,
    out: str | None = None,
    resume: str | None = None,
    checkpoint_every: float = 60.0,
    n_bins: int | None = None,
    steady_window: float = 1.0,
    blocks_per_chunk: int = 4,
    dtype=None,
    quiet: bool = False,
    length_over_h: float = 4.0,
    columns: int | None = None,
) -> dict:
    """Runs one or several channels (several: one vmapped batch) and returns the results.

    Args:
      specs: list of ChannelSpec.
      dp, duration, average_from: particle spacing [m], simulated time [s], start of the
        averaging window [s] (default: the second half of the run).
      init: "rest", "log-law" or "column".
      boundary: "periodic" or "inflow-outflow" (one channel only).
      cfg_kw: further Config options (sound_speed, cfl, dt, ...).
      out: HDF5 file to write (checkpoints go there too, every `checkpoint_every` wall seconds).
      resume: an earlier run's file to continue from.
      n_bins: profile bins over 1.05 D of each channel (D its model depth); default: one bin per
        particle row of each channel (`ProfileObserver`'s row bins), so that a channel's
        profile and U_model do not depend on the other channels of its batch.
      steady_window: length of the successive windows of the 2 % steady-state test [s].
      length_over_h: periodic channel length L / H.
      columns: instead, the periodic channel length in particle columns, L = columns x d_p (a
        uniform flow needs no longer channel than 10: docs/results.md).

    Returns:
      dict with the final state, profiles, time series, summary per channel and the Result.
    """
    cfg_kw = dict(cfg_kw or {})
    rows = n_bins is None  # default: each channel's own particle rows, as deep as the deepest's
    if rows:
        n_bins = max(int(np.ceil(1.05 * row_count(s.model_depth, dp))) for s in specs)
    average_from = 0.5 * duration if average_from is None else average_from
    if not 0 <= average_from < duration:
        raise ValueError(f"the averaging window starts at {average_from} s, which is not inside"
                         f" the run of {duration} s; choose --average-from below --time")
    if init not in INITS:
        raise ValueError(f"unknown --init {init!r}; expected one of {INITS}")
    inputs = {"specs": [s.inputs() for s in specs], "dp": dp, "duration": duration,
              "average_from": average_from, "sphere_diameter": sphere_diameter, "init": init,
              "turbulence": turbulence, "boundary": boundary, "cfg_kw": cfg_kw, "n_bins": n_bins,
              "dtype": str(jnp.dtype(dtype or jnp.zeros(()).dtype))}
    if rows:  # (files of runs before row bins, whose n_bins meant bins over 1.05 D, differ)
        inputs["bins"] = "rows"
    if length_over_h != 4.0:  # (only when set: files of runs before the option still resume)
        inputs["length_over_h"] = length_over_h
    if columns is not None:
        inputs["columns"] = columns
    scenes = build_scenes(specs, dp=dp, sphere_diameter=sphere_diameter, init=init,
                          turbulence=turbulence, cfg_kw=cfg_kw, dtype=dtype, boundary=boundary,
                          length_over_h=length_over_h, columns=columns)
    scene = scenes[0] if len(scenes) == 1 else stack(scenes)
    observer = ProfileObserver(n_bins=n_bins, window=duration - average_from,
                               **({"dp": dp, "offset": 0.5 if scene.cfg.noslip else 0.0}
                                  if rows else {}))

    carry, t0, steps0 = None, 0.0, np.zeros(len(specs), np.int64) if len(specs) > 1 else 0
    series = {"time": [], "depth_mean_u": [], ABOVE: [], "max_density_dev": []}
    # the datum plane above the zero-velocity plane and the row spacing, per channel
    shift = np.array([float(s.reference.shift(s.rd)) for s in specs])
    dz = np.array([s.model_depth / row_count(s.model_depth, dp) for s in specs])
    if len(specs) == 1:
        shift, dz = shift[0], dz[0]
    if resume is not None:
        ck = io.read_checkpoint(resume)
        if ck["inputs"] != json_roundtrip(inputs):
            raise ValueError(f"{resume!r} was written by a run with other inputs; resume it with"
                             " the same options, or start a new run")
        scene = dataclasses.replace(scene, cfg=scene.cfg.replace(**{
            k: v for k, v in ck["config"].items() if k in ("cell_capacity", "max_neighbors",
                                                           "rebuild_every", "skin")}))
        carry = io.carry_from_dict(ck["carry"], scene.state.rho.dtype)
        t0, steps0 = ck["time"], ck["steps"]
        series = {k: list(np.asarray(v)) for k, v in ck["series"].items()}
        if ABOVE not in series:  # (a file from before the series: unknown for its chunks)
            series[ABOVE] = [np.full_like(u, np.nan) for u in series["depth_mean_u"]]

    label = (specs[0].test_id or "channel") if len(specs) == 1 else f"{len(specs)} channels"
    progress = Progress(duration, quiet, label=label)
    last_ck = [time.perf_counter()]

    def on_chunk(info):
        c = info["carry"]
        ubar = np.asarray(diagnostics.depth_mean_velocity(c.state, c.tags))
        u_h = np.asarray(diagnostics.velocity_above(c.state, c.tags, shift, dz))
        dev = np.asarray(jnp.max(jnp.abs(c.state.rho / 1000.0 - 1.0), axis=-1))
        series["time"].append(info["time"].copy())
        series["depth_mean_u"].append(ubar)
        series[ABOVE].append(u_h)
        series["max_density_dev"].append(dev)
        progress(info["time"], info["steps"], info["wall"], u_h)  # the U to compare with data
        if out is not None and time.perf_counter() - last_ck[0] > checkpoint_every:
            io.write_checkpoint(out, carry=c, time=info["time"], steps=info["steps"] + steps0,
                                flags=info["flags"], cfg=info["cfg"], inputs=inputs,
                                series=series, described=outputs.RUN_FILE)
            last_ck[0] = time.perf_counter()

    res = simulate(scene, duration=duration, observer=observer, callback=on_chunk, carry=carry,
                   time_offset=t0, t_end=duration, blocks_per_chunk=blocks_per_chunk)
    progress.close()
    prof = diagnostics.profiles(res.accum, scene.params, observer)
    series_np = {k: np.asarray(v) for k, v in series.items()}
    summaries = []
    for i, s in enumerate(specs):
        pick = (lambda a, i=i: np.asarray(a)[i]) if len(specs) > 1 else np.asarray  # noqa: E731
        flags = int(pick(res.flags))
        ts = series_np["time"][:, i] if len(specs) > 1 else series_np["time"]
        us = series_np["depth_mean_u"][:, i] if len(specs) > 1 else series_np["depth_mean_u"]
        steady, t_steady, _ = diagnostics.steady_state(ts, us, steady_window)
        st_u = pick(prof["station_u"])
        u_mean = float(np.nansum(pick(prof["u"]) * pick(prof["count"]))
                       / max(float(np.sum(pick(prof["count"]))), 1e-30))
        summaries.append({
            "test_id": s.test_id, **_datum_summary(s, u_mean, pick(prof["z"]), pick(prof["u"])),
            "U_data": s.bulk_velocity, "steady": steady, "t_steady": t_steady,
            "uniformity": diagnostics.uniformity(st_u), "flags": flags,
            "status": status.describe(flags), "steps": int(pick(res.steps) + pick(steps0)),
            "fail_step": int(pick(res.fail_step)), "fail_time": float(pick(res.fail_time)),
        })
    result = {"result": res, "profiles": prof, "series": series_np, "summaries": summaries,
              "scene": scene, "inputs": inputs, "wall": res.wall,
              "datum": [s.reference.describe() for s in specs]}
    if out is not None:
        io.write_checkpoint(out, carry=_final_carry(res), time=res.time, steps=res.steps + steps0,
                            flags=res.flags, cfg=res.cfg, inputs=inputs, series=series,
                            described=outputs.RUN_FILE)
        io.write_results(out, state=res.state, kind=res.tags.kind, active=res.tags.active,
                         profiles=prof, series=series_np, inputs=inputs, cfg=res.cfg,
                         summary={"channels": summaries, "wall": res.wall},
                         datum=_datum_attribute(specs))
    return result


def _datum_summary(spec: ChannelSpec, u_mean: float, z, u) -> dict:
    """The summary fields that say how the depth is referred and what U_model is; (z, u): the
    model's profile (model z), for the part below the datum."""
    d = spec.reference
    z, u = np.asarray(z, float), np.nan_to_num(np.asarray(u, float))
    kw = dict(z=z, u=u, depth=spec.depth, rd=spec.rd, datum=d)
    return {"depth": spec.depth, "slope": spec.slope, "rd": spec.rd, **d.as_dict(),
            "model_depth": spec.model_depth, "U_mean": u_mean,
            "U_model": float(bulk_velocity(u_mean, **kw)),
            "layer_share": float(layer_share(u_mean, **kw)),
            "U_model_is": U_MODEL_IS}


U_MODEL_IS = ("the model's mean velocity over the stated depth H above the datum (jaxsph.datum;"
              " the flow below the datum is the layer_share of its discharge, not counted)")


def _datum_attribute(specs) -> str:
    """The run file's `datum` attribute: what H, z and U mean, per channel."""
    return json.dumps([{"test_id": s.test_id, **s.reference.as_dict(),
                        "H": s.depth, "model_depth": s.model_depth,
                        "meaning": s.reference.describe(),
                        "profiles_z": "z above the zero-velocity plane (the model's own z)",
                        "U_model": U_MODEL_IS}
                       for s in specs])


def _final_carry(res):
    from jaxsph.integrate import Carry

    shape = np.shape(res.flags)
    zi = jnp.zeros(shape, jnp.int32)
    dt = res.state.rho.dtype
    return Carry(state=res.state, tags=res.tags, placed=jnp.zeros(res.tags.active.shape, bool),
                 t_left=jnp.zeros(shape, dt), elapsed=jnp.zeros(shape, dt),
                 flags=jnp.asarray(res.flags, jnp.int32), steps=zi,
                 fail_elapsed=jnp.full(shape, -1.0, dt), max_count=zi, max_cell=zi,
                 accum=res.accum)


def json_roundtrip(d):
    """d as it reads back from JSON (tuples become lists), to compare with stored inputs."""
    return json.loads(json.dumps(d))



def run_columns(specs, *, model: str, dp: float, turbulence: str = "mixing-length",
                sphere_diameter: float = SPHERE_DIAMETER, out: str | None = None,
                scheme: str = "k17") -> dict:
    """The steady profiles of the reduced column models (`--fidelity column|lattice`).

    All channels are solved as one vmapped batch; the lattice column reproduces the sums of the
    2D `scheme` (`ColumnConfig.scheme`: "consistent" mirrors its rows above the surface).
    Returns summaries shaped like run_channels'.
    """
    from jaxsph import columns
    from jaxsph.state import make_params

    for s in specs:
        check_channel(depth=s.depth, slope=s.slope, rd=s.rd, dp=dp,
                      sphere_diameter=sphere_diameter, length=4 * s.depth, datum=s.reference)
    name = {"column": "continuum", "continuum": "continuum", "lattice": "lattice"}[model]
    depths = [s.model_depth for s in specs]
    cfg = columns.ColumnConfig(model=name, dp=dp, turbulence=turbulence,
                               max_depth=max(depths),
                               **({"scheme": scheme} if name == "lattice" else {}))
    params = make_params(rd=[s.rd for s in specs], slope=[s.slope for s in specs],
                         depth=depths, length=[4 * d for d in depths],
                         mass=np.ones(len(specs)), sphere_diameter=sphere_diameter,
                         body_force=np.zeros((len(specs), 2)))
    start = time.perf_counter()
    prof = columns.steady_profile(params, cfg)
    ubar = np.asarray(columns.depth_mean_velocity(prof))
    wall = time.perf_counter() - start
    summaries = []
    for i, s in enumerate(specs):
        ok = bool(np.asarray(prof.converged)[i])
        summaries.append({"test_id": s.test_id,
                          **_datum_summary(s, float(ubar[i]), np.asarray(prof.z)[i],
                                           np.asarray(prof.u)[i]),
                          "U_data": s.bulk_velocity, "steady": ok,
                          "uniformity": None, "flags": 0 if ok else status.NONFINITE,
                          "status": "ok" if ok else "column did not converge"})
    profiles = {k: np.asarray(getattr(prof, k)) for k in ("z", "u", "mask", "dudz", "tau")}
    if out is not None:
        io.write_columns(out, model=name, profiles=profiles,
                         summary={"channels": summaries, "wall": wall},
                         datum=_datum_attribute(specs))
    return {"summaries": summaries, "profiles": profiles, "wall": wall}
