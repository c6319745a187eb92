"""The README's main job (`jaxsph calibrate --model sph`) with today's code and with an earlier
commit's, one after the other on the same machine, cold (`JAXSPH_COMPILATION_CACHE=0`, a fresh
process each), so that a change's effect on the calibration's cost is measured side by side and
not against a figure from another day (this machine's speed swings up to 2 times with its load).

Run by hand (not part of the test suite), from the repository:

    python benchmarks/calibration_against_commit.py --commit 89e7cad --dp 0.004 \
        --out benchmarks/results/calibration_against_commit

The earlier commit runs from a detached `git worktree` of it (removed afterwards), today's code
from this checkout, each as `python -c "from jaxsph.cli import main; ..."` with its own tree first
on PYTHONPATH. CPU-s is user + system time of the child process (`resource.getrusage`). Keeps
each run's calibration.csv and log as OUT/<label>_<dp>.csv and .log (the rest of its outputs, in
a temporary folder, are dropped) and appends one line per run and one comparison line (the largest
relative difference in R_d and U_model over the tests) to OUT/summary.txt.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
LAUNCH = "import sys; from jaxsph.cli import main; sys.exit(main())"


def timed_calibration(tree: str, dp: float, out: str, extra: list[str]) -> tuple[float, float]:
    """Runs the calibration with the package of `tree`; returns (wall s, CPU s)."""
    env = dict(os.environ, PYTHONPATH=tree, JAXSPH_COMPILATION_CACHE="0")
    cmd = [sys.executable, "-c", LAUNCH, "calibrate", "--model", "sph", "--dp", str(dp),
           "--out", out, *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with open(out + ".log", "w") as log:
        subprocess.run(cmd, env=env, cwd=tempfile.gettempdir(), stdout=log,
                       stderr=subprocess.STDOUT, check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def largest_differences(a: str, b: str) -> tuple[float, float, int]:
    """Largest |x_a / x_b - 1| over the tests of two calibration.csv files, for R_d and U_model."""
    rows_a = {r["test_id"]: r for r in csv.DictReader(open(a))}
    rows_b = {r["test_id"]: r for r in csv.DictReader(open(b))}
    common = sorted(set(rows_a) & set(rows_b))

    def worst(key):
        return max(abs(float(rows_a[t][key]) / float(rows_b[t][key]) - 1.0) for t in common)

    return worst("R_d"), worst("U_model"), len(common)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--commit", required=True, help="the earlier commit to run beside today's code")
    ap.add_argument("--dp", type=float, default=0.004)
    ap.add_argument("--out", default="calibration_against_commit")
    ap.add_argument("--today-first", action="store_true",
                    help="run today's code first (default: the commit's first)")
    ap.add_argument("extra", nargs="*", help="further options for jaxsph calibrate (after --)")
    args = ap.parse_args(argv)
    args.out = os.path.abspath(args.out)  # (the runs start in a temporary folder)
    os.makedirs(args.out, exist_ok=True)
    head = subprocess.check_output(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"],
                                   text=True).strip()
    dirty = subprocess.check_output(["git", "-C", ROOT, "status", "--porcelain", "--", "jaxsph",
                                     "calibration"], text=True).strip()
    worktree = tempfile.mkdtemp(prefix="jaxsph_commit_")
    subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", worktree, args.commit],
                   check=True, capture_output=True)
    try:
        today = f"today_{head}" + ("_dirty" if dirty else "")
        runs = [(args.commit, worktree), (today, ROOT)]
        if args.today_first:
            runs.reverse()
        outputs = {}
        summary = open(os.path.join(args.out, "summary.txt"), "a")
        for label, tree in runs:
            kept = os.path.join(args.out, f"{label}_{args.dp * 1000:g}mm")
            out = tempfile.mkdtemp(prefix="jaxsph_calibration_")
            wall, cpu = timed_calibration(tree, args.dp, out, args.extra)
            shutil.copy(os.path.join(out, "calibration.csv"), kept + ".csv")
            shutil.copy(out + ".log", kept + ".log")
            shutil.rmtree(out)
            os.remove(out + ".log")
            outputs[label] = kept + ".csv"
            line = (f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} {label} d_p = "
                    f"{args.dp} m: wall {wall:.1f} s, CPU {cpu:.1f} s ({cpu / 60:.2f} CPU-min)")
            print(line, flush=True)
            summary.write(line + "\n")
        d_rd, d_u, n = largest_differences(outputs[today], outputs[args.commit])
        line = (f"  {today} against {args.commit} over {n} tests: R_d within {d_rd:.2e}, "
                f"U_model within {d_u:.2e} (relative)")
        print(line)
        summary.write(line + "\n")
        summary.close()
    finally:
        subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", worktree],
                       capture_output=True)


if __name__ == "__main__":
    main()
