"""Outputs say what they hold: units and meaning on every dataset, and a time series of the U
that is compared with the measured U."""

import json

import h5py
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import Interrupted

from jaxsph import diagnostics, outputs
from jaxsph.cli import main
from jaxsph.runner import ChannelSpec, run_channels
from jaxsph.state import FLUID, State, Tags

COARSE = dict(dp=0.004, init="log-law", quiet=True, blocks_per_chunk=1)  # (test_runner's)


def _datasets(f):
    found = {}

    def visit(name, obj):  # (a value returned would stop the visit)
        if isinstance(obj, h5py.Dataset):
            found[name] = obj

    f.visititems(visit)
    return found


def test_every_dataset_of_a_run_file_says_its_units_and_meaning_and_the_series_holds_U(tmp_path):
    """The smallest run of the command line (S004H40, crest datum, 10 columns, 4 ms: one chunk).
    Its series' U over H above the datum at the last chunk read 0.25239 m/s against the
    summary's U_model 0.25222 (+0.07 %; instantaneous against averaged over the last 2 ms),
    while the whole-depth mean depth_mean_u read 0.21245 (16 % low)."""
    out = tmp_path / "run.h5"
    assert main(["run", "S004H40", "--time", "0.004", "--columns", "10", "--out", str(out),
                 "--quiet", "--no-figures"]) == 0
    with h5py.File(out) as f:
        found = _datasets(f)
        assert {"series/U_over_H_above_datum", "series/depth_mean_u", "profiles/u",
                "state/pos", "checkpoint/accum/u"} <= set(found)
        for name, ds in found.items():
            assert {"units", "meaning"} <= set(ds.attrs), name
            assert ds.attrs["meaning"] != outputs.NOT_DESCRIBED and ds.attrs["units"] != "?", name
        assert found["series/U_over_H_above_datum"].attrs["units"] == "m/s"
        assert "above the datum" in found["series/U_over_H_above_datum"].attrs["meaning"]
        assert "whole model depth" in found["series/depth_mean_u"].attrs["meaning"]
        summary = json.loads(f.attrs["summary"])["channels"][0]
        u_h = f["series/U_over_H_above_datum"][()]
        u_all = f["series/depth_mean_u"][()]
    assert u_h[-1] == pytest.approx(summary["U_model"], rel=0.01)  # measured: +0.07 %
    assert u_all[-1] < 0.9 * summary["U_model"]  # the whole-depth mean is not comparable


def test_velocity_above_is_the_mean_over_H_above_each_channels_datum():
    """Two channels of a batch, rows of dz = 4 mm filling (0, D], u = z: the mean over (s, D] is
    (s + D) / 2. Channel 0's plane lies on a row boundary (exact), channel 1's inside a row,
    whose part above counts with the row's centre velocity: error <= dz^2 / (8 H)."""
    dz, rows = 0.004, 13
    z = (np.arange(rows) + 0.5) * dz  # the no-slip wall's rows
    depth = rows * dz
    pos = np.stack([np.zeros(rows), z], -1)
    vel = np.stack([z, np.zeros(rows)], -1)
    pad = lambda a: np.concatenate([a, np.full((2,) + a.shape[1:], 7.0)])  # noqa: E731
    state = State(pos=jnp.asarray(np.stack([pad(pos)] * 2)),
                  vel=jnp.asarray(np.stack([pad(vel)] * 2)), rho=jnp.full((2, rows + 2), 1e3))
    kind = np.full(rows + 2, FLUID)
    kind[-2] = 1  # a bed particle and an inactive slot, both left out
    active = np.r_[np.ones(rows + 1, bool), False]
    tags = Tags(kind=jnp.asarray(np.stack([kind] * 2)), active=jnp.asarray(np.stack([active] * 2)))
    shift = np.array([3 * dz, 0.0111])
    got = np.asarray(diagnostics.velocity_above(state, tags, shift, np.full(2, dz)))
    exact = (shift + depth) / 2
    assert got[0] == pytest.approx(exact[0], rel=1e-12)
    assert abs(got[1] - exact[1]) <= dz**2 / (8 * (depth - shift[1]))


def test_a_file_from_before_the_series_resumes_with_it_unknown_for_its_chunks(
        tmp_path, interrupt_run_after):
    """A checkpoint without series/U_over_H_above_datum (as files before it were written)
    resumes; the chunk it ran reads NaN, the resumed one the U over H. (test_runner's resume
    run and settings, so that the two share their compiled program.)"""
    spec = [ChannelSpec.from_case("S004H40")]

    out = str(tmp_path / "old.h5")
    interrupt_run_after(2)  # (after the first chunk's checkpoint)
    with pytest.raises(Interrupted):
        run_channels(spec, duration=0.004, out=out, checkpoint_every=0.0, **COARSE)
    interrupt_run_after(None)
    with h5py.File(out, "a") as f:
        assert f["series/time"].shape == (1,)
        del f["series/U_over_H_above_datum"]
    res = run_channels(spec, duration=0.004, out=out, resume=out, **COARSE)
    u_h = res["series"]["U_over_H_above_datum"]
    assert u_h.shape == res["series"]["time"].shape == (2,)
    assert np.isnan(u_h[0]) and np.isfinite(u_h[1])
    with h5py.File(out) as f:
        assert f["series/U_over_H_above_datum"].shape == (2,)
