"""Throughput of the 2D calibration's workload on one process with one core against two
processes with one core each (JAX's multi-controller runtime, jaxsph/distributed.py).

Run by hand (not part of the test suite):

    python benchmarks/multiprocess.py                          # 12 tests x 3 members, 2 s, 4 mm
    python benchmarks/multiprocess.py --duration 1 --repeats 1 --tests S004H40,S002H60

The workload is the first stage of `jaxsph calibrate --model sph` at d_p = 4 mm: every test
at its shipped 2D-calibrated R_d, `--members` realisations each, run by the calibration's own
`calibration.ensemble.run_ensemble` (its three buckets, its column starts, its chunks and host
checks) for `--duration` simulated seconds. Side by side in one invocation, `--repeats` times
in turn: one process pinned to core 0, then two processes (loopback coordinator) pinned to cores
0 and 1; each process's XLA runs on one thread (--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1) and has no persistent compilation cache.

Each process runs the stage twice: cold (the column starts and the compilation, which every
process does in full: these do not divide) and warm (the same stage again, its programs
compiled). Reported per configuration: the warm stage's wall time (the workload's throughput:
its fixed member-steps over that time), the chunks' throughput in member-steps per second
(every member's steps over the wall time between host checks, leaving out each bucket's first
chunk and any chunk over three times its bucket's median), and the cold stage's wall time. The
members' time-averaged U of the two configurations are compared bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results", "multiprocess.txt")
ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def worker(a) -> None:
    """One process of a configuration: pinned, joined, runs the stage, writes what it timed."""
    os.sched_setaffinity(0, {a.core})
    from jaxsph import distributed

    if a.processes > 1:
        distributed.join(distributed.Launch(f"127.0.0.1:{a.port}", a.processes, a.process_id,
                                            "options", 120.0))
    from calibration import ensemble
    from jaxsph import cases
    from jaxsph.runner import ChannelSpec

    tests = a.tests.split(",") if a.tests else [c.test_id for c in cases.flume_cases()]
    specs = [ChannelSpec.from_case(t, rd=cases.calibrated_rd(t, dp=a.dp, scheme="consistent"))
             for t in tests]
    s = ensemble.EnsembleSettings(dp=a.dp, duration=a.duration, window=a.duration / 2,
                                  members=a.members)
    buckets = []
    real = ensemble.run.simulate

    def timed(batch, *args, callback, **kw):
        chunks = []

        def cb(info):
            chunks.append((float(info["wall"]), int(np.sum(info["steps"]))))
            callback(info)

        res = real(batch, *args, callback=cb, **kw)
        buckets.append({"members": batch.size, "capacity": int(batch.cfg.capacity),
                        "chunks": chunks, "wall": float(res.wall),
                        "member_steps": int(np.sum(res.steps))})
        return res

    ensemble.run.simulate = timed
    t0 = time.perf_counter()
    ensemble.run_ensemble(specs, s, log=None)  # cold: column starts and compilation
    cold = time.perf_counter() - t0
    buckets.clear()
    t0 = time.perf_counter()
    res = ensemble.run_ensemble(specs, s, log=None)  # warm: the same stage again
    wall = time.perf_counter() - t0
    if distributed.process_index() == 0:
        with open(a.json, "w") as f:
            json.dump({"wall": wall, "cold": cold, "buckets": buckets,
                       "bulk": res.bulk.tolist(), "flags": res.flags.tolist()}, f)
    if a.processes > 1:
        distributed.barrier("benchmark done")


def steady_rate(buckets) -> tuple[float, float, int]:
    """(member-steps per second of the chunks after each bucket's first, member-steps timed,
    chunks left out) over all buckets: module docstring."""
    steps, seconds, dropped = 0, 0.0, 0
    for b in buckets:
        ch = np.asarray(b["chunks"], float)
        if len(ch) < 3:
            continue
        dt = np.diff(ch[:, 0])
        ds = np.diff(ch[:, 1])
        keep = dt <= 3.0 * np.median(dt)
        dropped += int(np.sum(~keep)) + 1
        steps += int(np.sum(ds[keep]))
        seconds += float(np.sum(dt[keep]))
    return steps / max(seconds, 1e-30), steps, dropped


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_config(n: int, a, folder: str) -> dict:
    """Starts the `n` processes of one configuration and waits for them."""
    out = os.path.join(folder, f"p{n}_{time.monotonic_ns()}.json")
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=ONE_THREAD,
               JAXSPH_COMPILATION_CACHE="0")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    procs = [subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--worker", "--processes", str(n),
         "--process-id", str(i), "--port", str(port), "--core", str(a.cores[i]), "--json", out,
         "--duration", str(a.duration), "--members", str(a.members), "--dp", str(a.dp),
         "--tests", a.tests or ""], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True) for i in range(n)]
    t0 = time.perf_counter()
    for p in procs:
        _, err = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"a worker failed ({p.returncode}):\n{err[-3000:]}")
    r = json.load(open(out))
    r["launch_wall"] = time.perf_counter() - t0
    r["rate"], r["timed_steps"], r["dropped"] = steady_rate(r["buckets"])
    return r


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=2.0, help="simulated s of every member")
    p.add_argument("--members", type=int, default=3)
    p.add_argument("--dp", type=float, default=0.004)
    p.add_argument("--tests", default=None, help="comma-separated ids (default: all twelve)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--cores", type=lambda s: [int(c) for c in s.split(",")], default=[0, 1],
                   help="the two cores to pin to (default 0,1)")
    p.add_argument("--out", default=RESULTS)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--processes", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--process-id", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--core", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--json", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        return worker(a)
    lines = [f"# python benchmarks/multiprocess.py {' '.join(argv or sys.argv[1:])}"
             f"   ({time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, load average"
             f" before {os.getloadavg()[0]:.2f})",
             f"# workload: {a.tests or 'the twelve tests'} x {a.members} members, d_p = {a.dp} m,"
             f" {a.duration:g} s each (calibration.ensemble.run_ensemble, its 3 buckets);"
             f" one XLA thread per process, pinned to cores {a.cores[0]} / {a.cores[:2]}"]
    rows = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as folder:
        for r in range(a.repeats):
            for n in (1, 2):
                res = run_config(n, a, folder)
                rows[n].append(res)
                line = (f"repeat {r + 1}, {n} process{'es' if n > 1 else ''}: warm stage"
                        f" {res['wall']:6.1f} s, chunks {res['rate']:7.1f} member-steps/s"
                        f" ({res['timed_steps']} member-steps, {res['dropped']} chunks left"
                        f" out); cold stage {res['cold']:6.1f} s; load"
                        f" {os.getloadavg()[0]:.2f}")
                print(line, flush=True)
                lines.append(line)
    same = all(np.array_equal(np.asarray(x["bulk"]), np.asarray(rows[1][0]["bulk"]))
               for x in rows[1] + rows[2])
    def ratio(key, inverse=False):
        best = (max if inverse else min)
        one, two = ([x[key] for x in rows[n]] for n in (1, 2))
        r_best = best(two) / best(one) if inverse else best(one) / best(two)
        r_med = (np.median(two) / np.median(one) if inverse
                 else np.median(one) / np.median(two))
        return f"best {r_best:.2f}x, median {r_med:.2f}x"

    lines += [
        f"speed of 2 processes over 1, the warm stage (its member-steps in its wall time):"
        f" {ratio('wall')} (goal 1.6x)",
        f"  the chunks alone (member-steps/s between host checks): {ratio('rate', True)}",
        f"  the cold stage (column starts and compilation included, which every process does"
        f" in full): {ratio('cold')}",
        f"members' U of one and two processes: {'the same bits' if same else 'DIFFER'}",
        f"load average after {os.getloadavg()[0]:.2f} (other work on this machine shares its"
        " cores and lowers both configurations' numbers)"]
    print("\n".join(lines[-5:]))
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "a") as f:
        f.write("\n".join(lines) + "\n\n")


if __name__ == "__main__":
    main()
