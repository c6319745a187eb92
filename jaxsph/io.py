"""HDF5 output and checkpoints.

One file per run: `inputs` (attributes: every option and the Config), `state` (final positions,
velocities, densities, kinds, active), `profiles` (the averaged profiles), `series` (time series of
the diagnostics, one row per chunk), `versions`, and `checkpoint` (the full loop carry, so that
`--resume FILE` continues bit-for-bit where the run stopped). Every dataset carries the string
attributes `units` and `meaning` (`jaxsph.outputs`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import outputs
from jaxsph.integrate import Carry
from jaxsph.state import Config, State, Tags


def versions() -> dict:
    import jaxsph

    return {"jaxsph": jaxsph.__version__, "jax": jax.__version__, "numpy": np.__version__,
            "h5py": h5py.__version__, "python": platform.python_version(),
            "backend": jax.default_backend()}


def _write_tree(group, tree: dict, described: dict | None = None):
    """Writes `tree` under `group`, each dataset with its `units` and `meaning` attributes
    (`outputs.describe` of its path in the file, from `described` and the loop carry's)."""
    for k, v in tree.items():
        if v is None:
            continue
        if isinstance(v, dict):
            _write_tree(group.require_group(k), v, described)
        else:
            if k in group:
                del group[k]
            ds = group.create_dataset(k, data=np.asarray(v))
            ds.attrs["units"], ds.attrs["meaning"] = outputs.describe(ds.name.lstrip("/"),
                                                                      described)


def _read_tree(group) -> dict:
    out = {}
    for k, v in group.items():
        out[k] = _read_tree(v) if isinstance(v, h5py.Group) else v[()]
    return out


def carry_to_dict(carry: Carry) -> dict:
    d = {f: getattr(carry, f) for f in Carry._fields if f not in ("state", "tags", "accum")}
    d["state"] = carry.state._asdict()
    d["tags"] = carry.tags._asdict()
    if carry.accum is not None:
        d["accum"] = dict(carry.accum)
    return d


def carry_from_dict(d: dict, dtype) -> Carry:
    cast = lambda a: jnp.asarray(a, dtype) if np.issubdtype(np.asarray(a).dtype, np.floating) \
        else jnp.asarray(a)  # noqa: E731
    fields = {f: cast(d[f]) for f in Carry._fields if f not in ("state", "tags", "accum")}
    state = State(**{k: cast(v) for k, v in d["state"].items()})
    tags = Tags(**{k: jnp.asarray(v) for k, v in d["tags"].items()})
    accum = {k: cast(v) for k, v in d["accum"].items()} if "accum" in d else None
    return Carry(state=state, tags=tags, accum=accum, **fields)


def tangent_to_dict(tangent) -> dict:
    """A `jaxsph.tangents.Tangent` as a tree of arrays (for a checkpoint)."""
    d = {"state": tangent.state._asdict()}
    if tangent.accum is not None:
        d["accum"] = dict(tangent.accum)
    return d


def tangent_from_dict(d: dict, dtype):
    """The `Tangent` of `tangent_to_dict` (arrays cast to the run's dtype)."""
    from jaxsph.tangents import Tangent

    cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    accum = {k: cast(v) for k, v in d["accum"].items()} if "accum" in d else None
    return Tangent(state=State(**{k: cast(v) for k, v in d["state"].items()}), accum=accum)


def write_checkpoint(path: str, *, carry: Carry, time, steps, flags, cfg: Config, inputs: dict,
                     series: dict, tangent=None, described: dict | None = None):
    """Atomically (write then rename) saves everything needed to resume a run (and its
    forward-mode tangent, `jaxsph.tangents`, where it carries one). `described`: (units,
    meaning) of the caller's datasets by path (its accumulator, `checkpoint/accum/...`, and
    series, `series/...`; `outputs.RUN_FILE` for a `jaxsph run`); the loop carry's are known."""
    tmp = path + ".tmp"
    with h5py.File(tmp, "w") as f:
        f.attrs["inputs"] = json.dumps(inputs)
        f.attrs["config"] = json.dumps(dataclasses.asdict(cfg))
        g = f.create_group("checkpoint")
        _write_tree(g, carry_to_dict(carry), described)
        if tangent is not None:
            _write_tree(f.create_group("tangent"), tangent_to_dict(tangent), described)
        g.attrs["time"] = json.dumps(np.asarray(time, float).tolist())
        g.attrs["steps"] = json.dumps(np.asarray(steps).tolist())
        g.attrs["flags"] = json.dumps(np.asarray(flags).tolist())
        _write_tree(f.create_group("series"), series, described)
        f.attrs["versions"] = json.dumps(versions())
    os.replace(tmp, path)


def check_run_file(path: str) -> None:
    """Raises FileNotFoundError or ValueError, saying what to do, unless `path` is a readable
    HDF5 file holding a jaxsph checkpoint (whether it is from the same scene is checked against
    its stored inputs by the caller)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path!r}: no such file; pass the --out file of an earlier"
                                " `jaxsph run` (default run_<id>.h5)")
    if not os.path.isfile(path):
        raise ValueError(f"{path!r} is not a file; pass the --out file of an earlier run")
    if not os.access(path, os.R_OK):
        raise ValueError(f"{path!r} cannot be read; check its permissions")
    if not h5py.is_hdf5(path):
        raise ValueError(f"{path!r} is not an HDF5 file; pass the .h5 file that an earlier"
                         " `jaxsph run --out FILE` wrote")
    try:
        with h5py.File(path, "r") as f:
            has = "checkpoint" in f and "inputs" in f.attrs
    except OSError as e:
        raise ValueError(f"{path!r} is an HDF5 file that cannot be opened ({e}); it may be"
                         " truncated: resume from an earlier copy or start a new run") from None
    if not has:
        raise ValueError(f"{path!r} holds no jaxsph checkpoint (a column-model result or"
                         " another program's file?); pass the file of a 2D `jaxsph run`")


def read_checkpoint(path: str) -> dict:
    """Reads a checkpoint (or a finished run's file): inputs, config, carry dict, time, series."""
    check_run_file(path)
    with h5py.File(path, "r") as f:
        g = f["checkpoint"]
        return {
            "inputs": json.loads(f.attrs["inputs"]),
            "config": json.loads(f.attrs["config"]),
            "carry": _read_tree(g),
            "time": np.asarray(json.loads(g.attrs["time"])),
            "steps": np.asarray(json.loads(g.attrs["steps"])),
            "flags": np.asarray(json.loads(g.attrs["flags"])),
            "series": _read_tree(f["series"]) if "series" in f else {},
            "tangent": _read_tree(f["tangent"]) if "tangent" in f else None,
        }


def write_results(path: str, *, state: State, kind, active, profiles: dict, series: dict,
                  inputs: dict, cfg: Config, summary: dict, datum: str | None = None,
                  described: dict | None = None):
    """Adds the final results to the run file (keeping its checkpoint group); `datum` (JSON)
    says where each channel's stated depth is referred and what its z and U mean; `described`
    what each dataset holds (default `outputs.RUN_FILE`)."""
    described = outputs.RUN_FILE if described is None else described
    mode = "a" if os.path.exists(path) else "w"
    with h5py.File(path, mode) as f:
        if datum is not None:
            f.attrs["datum"] = datum
        f.attrs["inputs"] = json.dumps(inputs)
        f.attrs["config"] = json.dumps(dataclasses.asdict(cfg))
        f.attrs["versions"] = json.dumps(versions())
        f.attrs["summary"] = json.dumps(summary)
        st = {"pos": state.pos, "vel": state.vel, "rho": state.rho, "kind": kind,
              "active": active}
        _write_tree(f.require_group("state"), st, described)
        _write_tree(f.require_group("profiles"), profiles, described)
        _write_tree(f.require_group("series"), series, described)


def write_columns(path: str, *, model: str, profiles: dict, summary: dict, datum: str):
    """A column-model run's file (`jaxsph run --fidelity column|lattice`): its steady profiles,
    each with its `units` and `meaning` (`outputs.COLUMN_FILE`), summary and datum."""
    with h5py.File(path, "w") as f:
        f.attrs["model"] = model
        f.attrs["summary"] = json.dumps(summary)
        f.attrs["datum"] = datum
        _write_tree(f.create_group("profiles"), profiles, outputs.COLUMN_FILE)
