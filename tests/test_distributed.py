"""Several processes (jaxsph/distributed.py): two local CPU processes give the one-process
results, and a bad launch ends with exit code 2 and its reason within its time bound."""

import json
import os
import socket
import subprocess
import sys
import textwrap
import time
import types

import numpy as np
import pytest

from jaxsph import distributed
from jaxsph.distributed import Launch, LaunchError, Split, launch_of
from jaxsph.runner import ChannelSpec, run_channels

# the settings of tests/test_runner.py and tests/test_calibration_2d.py, so that the one-process
# references share their compiled programs within one test session
COARSE = dict(dp=0.004, init="log-law", quiet=True, blocks_per_chunk=1)
SPECS = [ChannelSpec.from_case("S004H40"), ChannelSpec.from_case("S004H100")]
ENSEMBLE = dict(dp=0.004, duration=0.2, window=0.1, members=2, columns=10, chunk=0.02)
ENSEMBLE_SPEC = dict(depth=0.04, slope=0.004, rd=0.006, test_id="S004H40")

WORKER = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from jaxsph import distributed
    n, i, port, folder = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
    distributed.join(distributed.Launch(f"127.0.0.1:{port}", n, i, "options", 40.0))
    import jax
    jax.config.update("jax_enable_x64", True)  # (as tests/conftest.py, the reference's)
    import jaxsph.runner as runner
    from calibration import ensemble
    from jaxsph.runner import ChannelSpec, run_channels
    COARSE = dict(dp=0.004, init="log-law", quiet=True, blocks_per_chunk=1)
    specs = [ChannelSpec.from_case("S004H40"), ChannelSpec.from_case("S004H100")]
    main = distributed.is_main()
    if sys.argv[5] != "batch":
        s = ensemble.EnsembleSettings(**json.loads(sys.argv[5]))
        spec = [ChannelSpec(**json.loads(sys.argv[6]))]
        a = ensemble.run_ensemble(spec, s, workdir=f"{folder}/ens", log=None)
        b = ensemble.run_ensemble(spec, s, workdir=f"{folder}/ens", log=None)  # read back
        np.savez(f"{folder}/process_{i}.npz", bulk=a.bulk, bulk_again=b.bulk,
                 u=a.series[0]["u"], wu=a.accum[0]["wu"])
        print("WORKER-OK", i, jax.process_count())
        sys.exit(0)
    res = run_channels(specs, duration=0.006, out=f"{folder}/run.h5" if main else None,
                       **COARSE)  # (three chunks)
    real = runner.simulate

    def interrupted(*a, callback, **k):  # every process stops after its second chunk
        done = [0]

        def cb(info):
            callback(info)
            done[0] += 1
            if done[0] == 2:
                raise KeyboardInterrupt
        return real(*a, callback=cb, **k)

    runner.simulate = interrupted
    try:
        run_channels(specs, duration=0.006, out=f"{folder}/cut.h5" if main else None,
                     checkpoint_every=0.0, **COARSE)
    except KeyboardInterrupt:
        pass
    runner.simulate = real
    distributed.barrier("checkpoint written")
    resumed = run_channels(specs, duration=0.006, resume=f"{folder}/cut.h5", **COARSE)
    np.savez(f"{folder}/process_{i}.npz", vel=np.asarray(res["result"].state.vel),
             rho=np.asarray(res["result"].state.rho), flags=res["result"].flags,
             steps=res["result"].steps, devices=len(jax.devices()),
             summaries=json.dumps(res["summaries"]),
             resumed_vel=np.asarray(resumed["result"].state.vel),
             resumed_summaries=json.dumps(resumed["summaries"]))
    print("WORKER-OK", i, jax.process_count())
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    return dict(os.environ, JAX_PLATFORMS="cpu", JAXSPH_COMPILATION_CACHE="0",
                XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")


def _pair(tmp_path, *args):
    """Starts the worker as process 0 and 1 of two (loopback, a free port)."""
    port = _free_port()
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    return [subprocess.Popen([sys.executable, str(script), "2", str(i), str(port),
                              str(tmp_path), *args], env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for i in range(2)]


def _results(tmp_path, procs):
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
        assert "WORKER-OK" in out and out.split()[-1] == "2"  # (two processes in all)
    return [np.load(tmp_path / f"process_{i}.npz") for i in range(2)]


def test_two_processes_give_the_one_process_batch(tmp_path):
    """Two local CPU processes (loopback, gloo) each run one of the two channels of a batch:
    the same bits as one process (the state, the flags, the steps, every summary number), one
    set of outputs (process 0's); a run interrupted on both and resumed from process 0's
    checkpoint ends as the uninterrupted one. Measured: 20 to 30 s, the two processes'
    compilation of their chunk."""
    procs = _pair(tmp_path, "batch")
    one = run_channels(SPECS, duration=0.006, **COARSE)  # (meanwhile, in this process)
    two, other = _results(tmp_path, procs)
    assert int(two["devices"]) == 2  # (one CPU device per process, two in all)
    np.testing.assert_array_equal(two["vel"], np.asarray(one["result"].state.vel))
    np.testing.assert_array_equal(two["rho"], np.asarray(one["result"].state.rho))
    np.testing.assert_array_equal(two["flags"], one["result"].flags)
    np.testing.assert_array_equal(two["steps"], one["result"].steps)
    assert json.loads(str(two["summaries"])) == json.loads(json.dumps(one["summaries"]))
    np.testing.assert_array_equal(other["vel"], two["vel"])  # every process has the batch
    # interrupted after its second chunk and resumed from process 0's checkpoint, on both
    np.testing.assert_array_equal(two["resumed_vel"], two["vel"])
    assert json.loads(str(two["resumed_summaries"])) == json.loads(str(two["summaries"]))
    assert sorted(os.listdir(tmp_path)) == ["cut.h5", "process_0.npz", "process_1.npz",
                                            "run.h5", "worker.py"]  # (one writer, no .tmp)


@pytest.mark.slow  # (measured 45 s on a loaded machine: the column start and a second chunk)
def test_two_processes_give_the_one_process_ensemble(tmp_path):
    """The two members of a 2D calibration ensemble on two processes: the same bits as one
    (the members' U, their U(t), their row sums), its checkpoint written once and read back by
    both."""
    from calibration import ensemble

    procs = _pair(tmp_path, json.dumps(ENSEMBLE), json.dumps(ENSEMBLE_SPEC))
    ens = ensemble.run_ensemble([ChannelSpec(**ENSEMBLE_SPEC)],
                                ensemble.EnsembleSettings(**ENSEMBLE), log=None)
    two, other = _results(tmp_path, procs)
    for key in ("bulk", "u", "wu"):
        np.testing.assert_array_equal(other[key], two[key])
    np.testing.assert_array_equal(two["bulk"], ens.bulk)
    np.testing.assert_array_equal(two["u"], ens.series[0]["u"])
    np.testing.assert_array_equal(two["wu"], ens.accum[0]["wu"])
    np.testing.assert_array_equal(two["bulk_again"], two["bulk"])
    assert sorted(os.listdir(tmp_path / "ens")) == ["bucket_0.h5"]


def _cli(*args):
    return subprocess.Popen([sys.executable, "-m", "jaxsph.cli", "run", "S004H40", "--time",
                             "0.002", *args], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_bad_launches_exit_2_with_their_reason_within_their_timeout():
    """Process 0 of two alone and process 1 of two alone (a 2 s join timeout): each ends with
    exit code 2 and the reason, no traceback, within the timeout plus start-up; two processes
    that disagree on the count, or on an option, are both refused at once, saying what
    differs. The six processes run at the same time (measured: 6 to 10 s in all)."""
    def launch(port, n, i, *more, timeout="30"):
        return _cli("--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n),
                    "--process-id", str(i), "--join-timeout", timeout, *more)

    ports = [_free_port() for _ in range(4)]
    start = time.perf_counter()
    alone = [launch(ports[0], 2, 0, timeout="2"), launch(ports[1], 2, 1, timeout="2")]
    counts = [launch(ports[2], 2, 0), launch(ports[2], 3, 1)]
    options = [launch(ports[3], 2, 0), launch(ports[3], 2, 1, "--dp", "0.005")]
    errs = [p.communicate(timeout=60)[1] for p in alone + counts + options]
    wall = time.perf_counter() - start
    assert [p.returncode for p in alone + counts + options] == [2] * 6, errs
    assert "only 1 of 2 processes joined within 2 s" in errs[0], errs[0]
    assert "missing process id(s) 1" in errs[0]
    assert "no answer from process 0 at 127.0.0.1:" in errs[1], errs[1]
    assert all("--num-processes 3, process 0 with 2" in e for e in errs[2:4]), errs[2:4]
    assert all("other options than process 0" in e for e in errs[4:]), errs[4:]
    assert "Traceback" not in "".join(errs)
    assert wall < 30, wall


def test_the_launch_comes_from_the_options_then_the_environment():
    args = types.SimpleNamespace(coordinator="10.0.0.1:23456", num_processes=2, process_id=1,
                                 join_timeout=None)
    assert launch_of(args, environ={}) == Launch("10.0.0.1:23456", 2, 1, "options", 45.0)
    env = {"JAXSPH_COORDINATOR": "h:1234", "JAXSPH_NUM_PROCESSES": "4",
           "JAXSPH_PROCESS_ID": "3", "JAXSPH_JOIN_TIMEOUT": "10"}
    assert launch_of(None, environ=env) == Launch("h:1234", 4, 3, "environment", 10.0)
    # the variables the user tried (JAX's own reads only the first)
    env = {"JAX_COORDINATOR_ADDRESS": "h:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"}
    assert launch_of(None, environ=env).num_processes == 2
    assert launch_of(None, environ={}) is None or distributed._cluster_launch() is not None
    one = types.SimpleNamespace(coordinator=None, num_processes=1, process_id=None,
                                join_timeout=None)
    assert launch_of(one, environ={}) is None  # (one process, e.g. inside an allocation)
    for bad, message in ((dict(num_processes=None), "needs --num-processes"),
                         (dict(coordinator="nohost"), "expected HOST:PORT"),
                         (dict(process_id=2), "ids of 2 processes are 0 .. 1"),
                         (dict(join_timeout=-1.0), "positive number of seconds")):
        with pytest.raises(LaunchError, match=message):
            launch_of(types.SimpleNamespace(**{**vars(args), **bad}), environ={})
    with pytest.raises(LaunchError, match="expected an integer"):
        launch_of(None, environ={**env, "JAX_NUM_PROCESSES": "two"})


def test_a_split_gives_every_member_to_one_process_and_pads_to_equal_slices():
    for size, count in ((12, 2), (5, 2), (3, 4), (1, 2), (7, 3)):
        splits = [Split(size, count, p) for p in range(count)]
        real = [np.arange(*s.bounds(p)) for p, s in enumerate(splits)]
        assert np.array_equal(np.concatenate(real), np.arange(size))  # contiguous, once each
        assert all(s.rows().size == splits[0].per == -(-size // count) for s in splits)
        for s, r in zip(splits, real, strict=True):  # padding repeats a member of the slice
            assert set(s.rows()) == (set(r) if r.size else {0})
