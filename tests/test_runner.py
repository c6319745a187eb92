"""End-to-end runs: the command line, bad input, checkpoint/resume, the twelve-test batch."""

import json
import os

import h5py
import numpy as np
import pytest
from conftest import Interrupted

import jaxsph
import jaxsph.runner as runner
from jaxsph.cli import main
from jaxsph.runner import ChannelSpec, run_channels

COARSE = dict(dp=0.004, init="log-law", quiet=True, blocks_per_chunk=1)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "--depth", "-0.05", "--slope", "0.004"], "depth H = -0.05 m must be positive"),
        (["run", "S004H50", "--rd", "0.03"], "outside (0, d_s]"),
        (["run", "S004H40", "--dp", "0.006"], "at least 10 are needed"),
        (["run", "S004H40", "--datum-offset", "0.03"], "beyond the sphere"),
        (["run", "S004H41"], "unknown test id 'S004H41'"),
        (["run", "S004H50", "--time", "1", "--average-from", "2"], "not inside the run"),
        (["run", "S004H50", "--all"], "exactly one of"),
        (["run", "S004H50", "--length", "2", "--boundary", "inflow-outflow"], "drop --length"),
        (["run", "S004H50", "--length", "-1"], "positive multiple of the depth"),
        (["run", "S004H40", "--time", "-1"],
         "--time -1: the simulated time must be a positive duration"),
        (["run", "S004H40", "--time", "nan"], "the simulated time must be a positive"),
        (["run", "S004H40", "--average-from", "-1"], "must start at a time >= 0"),
        (["run", "S004H40", "--cfl", "0"], "--cfl 0 must lie in (0, 2]"),
        (["run", "S004H40", "--sound-speed", "-16"], "--sound-speed -16 must be a positive"),
        (["run", "S004H40", "--dp", "0"], "--dp 0 must be a positive"),
        (["run", "S004H40", "--rd", "-0.01"], "--rd -0.01 must be a positive roughness"),
        (["run", "S004H40", "--columns", "5"], "--columns 5: the neighbour grid needs"),
        (["run", "S004H40", "--columns", "10", "--length", "2"], "not both"),
        (["run", "S004H50", "--columns", "10", "--boundary", "inflow-outflow"],
         "so drop --columns"),
        (["run", "S004H40", "--resume", "no_such_file.h5"], "no such file"),
        (["run", "S004H40", "--out", "no_such_folder/run.h5"], "does not exist; create it"),
    ],
)
def test_bad_input_exits_2_with_a_message_before_compiling(argv, message, capsys, monkeypatch):
    def no_compile(*a, **k):  # any simulation would mean the input was not checked first
        raise AssertionError("simulate() was reached")

    monkeypatch.setattr(runner, "simulate", no_compile)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize("kind", ["text", "folder", "truncated", "hdf5-without-checkpoint"])
def test_resume_from_a_file_of_the_wrong_kind_says_what_is_wrong(kind, tmp_path, capsys,
                                                                 monkeypatch):
    """Every kind of wrong --resume file is named, with what to do, exit 2, before compiling."""
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: pytest.fail("simulate() reached"))
    path = tmp_path / "prev.h5"
    if kind == "text":
        path.write_text("z,u\n0.01,0.2\n")
    elif kind == "folder":
        path.mkdir()
    elif kind == "hdf5-without-checkpoint":
        with h5py.File(path, "w") as f:
            f.create_dataset("profiles/u", data=np.zeros(3))
    else:  # a checkpoint cut short by a full disk
        with h5py.File(path, "w") as f:
            f.create_dataset("checkpoint/x", data=np.zeros(10000))
        path.write_bytes(path.read_bytes()[:4000])
    assert main(["run", "S004H40", "--resume", str(path)]) == 2
    err = capsys.readouterr().err
    expected = {"text": "is not an HDF5 file", "folder": "is not a file",
                "truncated": "cannot be opened", "hdf5-without-checkpoint": "holds no jaxsph"}
    assert expected[kind] in err and str(path) in err and "Traceback" not in err


def test_run_command_writes_hdf5_and_figures(tmp_path):
    out = tmp_path / "run.h5"
    rc = main(["run", "S004H40", "--time", "0.004", "--columns", "10", "--out", str(out),
               "--quiet"])
    assert rc == 0
    with h5py.File(out) as f:
        assert {"state", "profiles", "series", "checkpoint"} <= set(f)
        assert f["state/vel"].shape[1] == 2
        assert json.loads(f.attrs["inputs"])["columns"] == 10
        fluid = (f["state/kind"][()] == jaxsph.FLUID) & f["state/active"][()]
        (datum,) = json.loads(f.attrs["datum"])  # the file says where H is measured from
        assert datum["datum"] == "crest" and "crests" in datum["meaning"]
        depth = datum["model_depth"]  # H + R_d: the water above the zero-velocity plane
        assert depth == pytest.approx(0.04 + json.loads(f.attrs["inputs"])["specs"][0]["rd"])
        assert fluid.sum() == 10 * round(depth / 0.004)  # 10 columns of its 4 mm rows
        u = f["profiles/u"][()]
        assert np.nanmax(u) > 0.1  # the log-law start is moving
        assert "jax" in f.attrs["versions"]
    assert (tmp_path / "run_fields.png").stat().st_size > 10_000
    assert (tmp_path / "run_profiles.png").stat().st_size > 10_000


def test_resumed_run_equals_uninterrupted_run(tmp_path, interrupt_run_after):
    spec = [ChannelSpec.from_case("S004H40")]
    full = run_channels(spec, duration=0.006, **COARSE)  # three chunks of 30 steps

    out = str(tmp_path / "ck.h5")
    interrupt_run_after(2)  # (after the first chunk's checkpoint)
    with pytest.raises(Interrupted):
        run_channels(spec, duration=0.006, out=out, checkpoint_every=0.0, **COARSE)
    interrupt_run_after(None)
    resumed = run_channels(spec, duration=0.006, out=out, resume=out, **COARSE)
    a, b = full["result"], resumed["result"]
    assert b.time == pytest.approx(a.time, abs=0)
    np.testing.assert_array_equal(np.asarray(a.state.vel), np.asarray(b.state.vel))
    np.testing.assert_array_equal(full["profiles"]["u"], resumed["profiles"]["u"])
    assert resumed["summaries"][0]["steps"] == full["summaries"][0]["steps"]


def test_resume_refuses_a_file_from_other_inputs(tmp_path):
    spec = [ChannelSpec.from_case("S004H40")]
    out = str(tmp_path / "a.h5")
    run_channels(spec, duration=0.002, out=out, **COARSE)
    with pytest.raises(ValueError, match="other inputs"):
        run_channels(spec, duration=0.004, out=str(tmp_path / "b.h5"), resume=out, **COARSE)


def test_a_channels_summary_does_not_depend_on_the_other_channels_of_its_batch():
    """The summary's U_model (the bulk over H above the datum, which reads the profile's bins
    below the datum) of each channel of a batch equals its single run's: with bins sized for
    the shallowest channel of the batch, S004H100 read 0.57737 in the twelve-test batch and
    0.57482 alone. The slow twelve-test check of the same, at two channels (8 s)."""
    specs = [ChannelSpec.from_case("S004H40"), ChannelSpec.from_case("S004H100")]
    batch = run_channels(specs, duration=0.002, **COARSE)
    for i, spec in enumerate(specs):
        single = run_channels([spec], duration=0.002, **COARSE)["summaries"][0]
        for key in ("U_model", "U_mean", "layer_share"):
            assert batch["summaries"][i][key] == pytest.approx(single[key], rel=1e-10), key
    z = batch["profiles"]["z"]  # each channel's bins are its own rows, not the batch's
    assert z[0, 1] - z[0, 0] == pytest.approx(specs[0].model_depth / 13)
    assert z[1, 1] - z[1, 0] == pytest.approx(specs[1].model_depth / 28)


@pytest.mark.slow
def test_all_twelve_tests_in_one_batch_equal_separate_runs():
    """Guards the twelve-test vmapped batch against single runs: every test's reported U_model
    (and U_mean, layer_share) to 1e-10, and the velocities of the shallowest and the deepest to
    1e-11 (about a minute: a compiled program per single run's size; the default suite checks
    the summaries at two channels)."""
    from jaxsph.cases import flume_cases

    specs = [ChannelSpec.from_case(c.test_id) for c in flume_cases()]
    batch = run_channels(specs, duration=0.002, **COARSE)
    assert len(batch["summaries"]) == 12
    assert all(s["flags"] == 0 for s in batch["summaries"])
    for i, spec in enumerate(specs):
        single = run_channels([spec], duration=0.002, **COARSE)
        for key in ("U_model", "U_mean", "layer_share"):
            assert batch["summaries"][i][key] == pytest.approx(single["summaries"][0][key],
                                                               rel=1e-10), (spec.test_id, key)
        if i in (0, 4):  # the shallowest and the deepest test
            n = single["scene"].n_particles
            np.testing.assert_allclose(np.asarray(batch["result"].state.vel[i][:n]),
                                       np.asarray(single["result"].state.vel), rtol=0,
                                       atol=1e-11)


def test_run_with_a_column_fidelity_solves_all_twelve_in_one_batch(tmp_path, capsys):
    out = tmp_path / "lat.h5"
    assert main(["run", "--all", "--fidelity", "lattice", "--dp", "0.004", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert table.count(" ok") == 12
    with h5py.File(out) as f:
        u = f["profiles/u"][()]
        assert u.shape[0] == 12 and np.all(np.isfinite(u))


def test_run_command_with_inflow_outflow_buffers(tmp_path):
    out = tmp_path / "io.h5"
    rc = main(["run", "S004H40", "--boundary", "inflow-outflow", "--time", "0.004", "--out",
               str(out), "--quiet"])
    assert rc == 0
    with h5py.File(out) as f:
        kinds = set(np.unique(f["state/kind"][()][f["state/active"][()]]).tolist())
    assert kinds == {0, 1, 2, 3}  # fluid, bed, inflow and outflow particles are all there
    assert (tmp_path / "io_profiles.png").exists()


def test_open_channel_inputs_without_a_scheme_are_the_k17_runs_of_before_issue_15():
    """Open runs before issue 15 stored no scheme (k17 was the only one): their inputs must build
    the k17 channel with the reference study's buffers, and the default the consistent one."""
    spec = [ChannelSpec.from_case("S004H50", rd=0.012)]
    kw = dict(dp=0.004, sphere_diameter=0.024, init="rest", turbulence="mixing-length",
              dtype=None, boundary="inflow-outflow")
    old = runner.build_scenes(spec, cfg_kw={"cfl": 0.25}, **kw)[0]
    new = runner.build_scenes(spec, cfg_kw={"cfl": 0.25, "scheme": "consistent"}, **kw)[0]
    assert old.cfg.scheme == "k17" and old.boundary.outlet == "frozen"
    assert old.boundary.interpolation == "shepard" and old.cfg.ghost_capacity == 0
    assert new.cfg.scheme == "consistent" and new.boundary.outlet == "cross"
    assert old.boundary.source == "inlet" and new.boundary.source == "outlet"
    assert new.boundary.interpolation == "row" and new.cfg.ghost_capacity > 0


def test_the_command_line_keeps_compiled_programs_in_a_cache_it_can_be_told_not_to(
        tmp_path, monkeypatch):
    import jax

    from jaxsph.cli import compilation_cache

    before = jax.config.jax_compilation_cache_dir
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv("JAXSPH_COMPILATION_CACHE", "0")
    assert compilation_cache() is None
    monkeypatch.setenv("JAXSPH_COMPILATION_CACHE", "1")
    try:
        path = compilation_cache()
        assert path == str(tmp_path / "jaxsph" / "xla") and os.path.isdir(path)
        assert jax.config.jax_compilation_cache_dir == path
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "own"))
    assert compilation_cache() == str(tmp_path / "own")  # the user's own, left to JAX
