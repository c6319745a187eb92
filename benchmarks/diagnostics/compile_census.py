"""What a command compiles: a census of its XLA programs from JAX's compile log (issue 27).

    python benchmarks/diagnostics/compile_census.py -- jaxsph calibrate --model sph \
        --tests S002H60 --dp 0.005 --out /tmp/census
    python benchmarks/diagnostics/compile_census.py --log saved_log.txt   # a saved compile log

Runs the command once in a subprocess with an empty compilation cache (JAXSPH_COMPILATION_CACHE=0)
and JAX_LOG_COMPILES=1, and reports: the programs that took at least --large seconds to compile
(name, input shapes' leading dimensions, seconds), the total compilation and tracing seconds, how
many small programs (eager jax.numpy operations, each compiled on first use) there were, and the
command's CPU and wall seconds. A program compiled twice with the same name and shapes differs in
its static arguments (a configuration: in a 2D run, neighbour-search sizes or, before issue 27's
change, the list's rebuild interval).
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import time

COMPILED = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.e+-]+) sec")
TRACED = re.compile(r"Finished (?:tracing|jaxpr to MLIR module conversion) .* in ([0-9.e+-]+) sec")
SHAPES = re.compile(r"Compiling (\S+) with global shapes and types \((.*?)\)\. Argument")


def census(log: str, large: float) -> dict:
    """The programs of a compile log: [(name, shapes, seconds)] of the large ones, totals."""
    big, small, small_s, total, traced = [], 0, 0.0, 0.0, 0.0
    shapes = None
    for line in log.splitlines():
        m = SHAPES.search(line)
        if m:
            dims = re.findall(r"\[([0-9,]*)\]", m.group(2))
            lead = sorted({int(d.split(",")[0]) for d in dims if d}, reverse=True)
            shapes = ", ".join(str(d) for d in lead[:2])  # the batch's size, usually first
            continue
        m = COMPILED.search(line)
        if m:
            s = float(m.group(2))
            total += s
            if s >= large:
                big.append((m.group(1), shapes, s))
            else:
                small, small_s = small + 1, small_s + s
            continue
        m = TRACED.search(line)
        if m:
            traced += float(m.group(1))
    return {"large": big, "small": small, "small_s": small_s, "compile_s": total,
            "trace_s": traced}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--large", type=float, default=1.0, help="a program this slow is listed [s]")
    ap.add_argument("--out", default=None, help="also write the report here")
    ap.add_argument("--log", default=None,
                    help="census this saved compile log (JAX_LOG_COMPILES=1) instead of running")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command")
    args = ap.parse_args(argv)
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if args.log:
        with open(args.log) as f:
            c = census(f.read(), args.large)
        head = [f"log: {args.log}"]
    else:
        if not cmd:
            ap.error("give the command after --, or --log")
        env = dict(os.environ, JAXSPH_COMPILATION_CACHE="0", JAX_LOG_COMPILES="1")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        if proc.returncode:
            sys.stderr.write(proc.stdout[-2000:] + proc.stderr[-4000:])
            raise SystemExit(f"the command failed (exit {proc.returncode})")
        c = census(proc.stdout + proc.stderr, args.large)
        head = [f"command: {' '.join(cmd)}",
                f"cpu {cpu:.1f} s, wall {wall:.1f} s (an empty compilation cache)"]
    lines = head + [
        f"compilation {c['compile_s']:.1f} s in {len(c['large']) + c['small']} programs;"
        f" tracing and lowering {c['trace_s']:.1f} s",
        f"programs of >= {args.large:g} s: {len(c['large'])}"]
    lines += [f"  {s:6.2f} s  {name}  [{shapes}]" for name, shapes, s in c["large"]]
    lines.append(f"smaller programs: {c['small']}, {c['small_s']:.1f} s")
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
