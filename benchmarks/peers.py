"""Side-by-side step throughput of jaxsph, jax-sph 0.1.0 and PySPH 1.0b2 on one machine, one run.

Run by hand (not part of the test suite; the first run installs the peers, about 5 minutes):

    python benchmarks/peers.py                       # install if needed, run all, write results
    python benchmarks/peers.py --envs ~/.cache/jaxsph-peers --repeats 3
    python benchmarks/peers.py --only jaxsph pysph   # a subset (jaxsph, jax-sph, pysph)

What it measures: particle-steps per second (particles x steps / wall time of the steps) of the
same kind of 2D weakly compressible workload in each code, about 10,000 particles, cubic spline
kernel, h = 1.2 d_p, each run as that code runs natively:
- jaxsph (this repository, the project's python): a periodic Poiseuille box (`scenes.poiseuille`,
  9405 fluid + 570 wall particles, laminar), predictor-corrector; also in float64, with the
  leapfrog integrator where `Config` has one, and the project's open channel (mixing length,
  drag) for context. Driver: `benchmarks/peers_drivers/jaxsph_box.py`.
- jax-sph 0.1.0 (JAX, its own Python 3.10 venv): its Taylor-Green box, 100 x 100, through its
  library API (solver, neighbour list, `si_euler`); float32 and its default float64.
  Driver: `benchmarks/peers_drivers/jax_sph_tgv.py`.
- PySPH 1.0b2 (Cython, its own venv): its `taylor_green` example, 100 x 100, `WCSPHScheme` with
  the PEC integrator, float64, OpenMP on 2 threads and serial.
  Driver: `benchmarks/peers_drivers/pysph_tgv.py`.

Each driver runs in a subprocess with its environment's python and prints one JSON line: what it
ran (particles, kernel, h/d_p, integrator, precision, threads), the median seconds per step over
`--repeats` timed repeats (compilation and warm-up excluded), the force evaluations per step,
counted at run time (jaxsph: 2 per predictor-corrector step; jax-sph and PySPH: 1), and a physics
check of the run (Taylor-Green kinetic energy against exp(-16 pi^2 nu t); Poiseuille start-up
velocity against f t), so that no code is timed on a flow that has gone wrong. The table
gives both rates, per step and per force evaluation (particle-steps/s x evaluations per step), and
their ratios to jaxsph's Poiseuille predictor-corrector row of the same precision.

The peers live in their own virtual environments under `--envs` (default ~/.cache/jaxsph-peers,
outside the repository), created by this script: they are never dependencies of jaxsph.
jax-sph 0.1.0 declares Requires-Python <= 3.11, which pip reads as excluding 3.11.x, so its venv is
made with a Python 3.10 (`--python310`, else `python3.10` on PATH or under ~/.pyenv). PySPH 1.0b2
is built from source with `--no-build-isolation` after numpy, cython, mako, compyle, cyarray and
beaker. A code that fails to install or run is recorded with the reason, and the others are still
reported.

Writes `benchmarks/results/peers.csv` and `benchmarks/results/peers.md` (table, command, machine).
The machine is shared: the 1-minute load average is recorded before and after every run, and
each driver reports its CPU time over the wall time of its timed steps (2.0 = both cores busy for
it; well under 1 = it waited for other work).
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DRIVERS = HERE / "peers_drivers"
RESULTS = HERE / "results"
JAX_SPH = "jax-sph==0.1.0"
PYSPH = "pysph==1.0b2"
PYSPH_BUILD_DEPS = ["numpy", "cython", "mako", "compyle", "cyarray", "beaker", "setuptools",
                    "wheel"]
RUN_TIMEOUT_S = 1200


def load() -> float:
    return os.getloadavg()[0]


def log_tail(text: str, lines: int = 8) -> str:
    keep = [ln for ln in text.strip().splitlines() if not ln.startswith("WARNING: Location")]
    return " | ".join(keep[-lines:])


def find_python310(explicit: str | None) -> str:
    """A working Python 3.10 interpreter, for jax-sph 0.1.0's Requires-Python <= 3.11."""
    candidates = [explicit] if explicit else []
    candidates += [shutil.which("python3.10")]
    candidates += sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.10*/bin/python3.10")))
    for exe in filter(None, candidates):
        try:
            out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=30)
        except OSError:
            continue
        if out.returncode == 0 and out.stdout.startswith("Python 3.10"):
            return exe
    raise RuntimeError("no working Python 3.10 found (jax-sph 0.1.0 needs one; pass "
                       "--python310 PATH, e.g. ~/.pyenv/versions/3.10.13/bin/python3.10)")


def pip(py: Path, args: list[str], logf) -> None:
    cmd = [str(py), "-m", "pip", "install", "--disable-pip-version-check", *args]
    logf.write(f"$ {shlex.join(cmd)}\n")
    logf.flush()
    res = subprocess.run(cmd, stdout=logf, stderr=subprocess.STDOUT, timeout=3600)
    if res.returncode:
        raise RuntimeError(f"{shlex.join(cmd[3:])} exited {res.returncode}")


def ensure_env(*, name: str, base_python: str, probe: str, install, envs: Path) -> Path:
    """The python of venv `envs/name`, created and installed if `probe` does not import there."""
    env = envs / name
    py = env / "bin" / "python"
    if py.exists():
        ok = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, timeout=300)
        if ok.returncode == 0:
            return py
    envs.mkdir(parents=True, exist_ok=True)
    log = envs / f"{name}-install.log"
    print(f"installing {name} into {env} (log: {log}) ...", flush=True)
    with open(log, "w") as logf:
        if not py.exists():
            subprocess.run([base_python, "-m", "venv", str(env)], check=True, stdout=logf,
                           stderr=subprocess.STDOUT)
        try:
            install(py, logf)
        except (RuntimeError, subprocess.TimeoutExpired) as e:
            logf.flush()
            raise RuntimeError(f"{e}; log tail: {log_tail(log.read_text())}") from None
    ok = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, timeout=300)
    if ok.returncode:
        raise RuntimeError(f"installed, but `{probe}` fails: {log_tail(ok.stderr, 3)}")
    return py


def install_jax_sph(py, logf):
    pip(py, ["--upgrade", "pip"], logf)
    pip(py, [JAX_SPH], logf)


def install_pysph(py, logf):
    pip(py, ["--upgrade", "pip"], logf)
    pip(py, PYSPH_BUILD_DEPS, logf)
    pip(py, ["--no-build-isolation", PYSPH], logf)


def run_driver(label: str, cmd: list[str], env_extra: dict | None = None) -> dict:
    """Runs one driver; its result (the last JSON line on stdout) or a failure record."""
    env = dict(os.environ, **(env_extra or {}))
    load0, t0 = load(), time.perf_counter()
    print(f"--- {label}: {shlex.join(cmd)}", flush=True)
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=RUN_TIMEOUT_S,
                             cwd=HERE.parent)
        lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
        if res.returncode or not lines:
            out = {"ok": False, "error": f"exit {res.returncode}: "
                   f"{log_tail(res.stderr or res.stdout, 4)}"}
        else:
            out = json.loads(lines[-1])
    except subprocess.TimeoutExpired:
        out = {"ok": False, "error": f"timed out after {RUN_TIMEOUT_S} s"}
    out.update(label=label, load_before=load0, load_after=load(),
               wall_s=time.perf_counter() - t0)
    if out.get("ok") is False and "error" not in out:
        out["error"] = f"driver reported a failed check: {out.get('check')}"
    msg = (f"{out['seconds_per_step'] * 1e3:.2f} ms/step, {out.get('check', '')}"
           if "seconds_per_step" in out and "error" not in out else out.get("error"))
    print(f"    {msg}  [load {load0:.2f} -> {out['load_after']:.2f}, {out['wall_s']:.0f} s]",
          flush=True)
    return out


def cases(args, pythons: dict) -> list[tuple[str, str, list[str], dict | None]]:
    """(code, label, command, extra environment) of every run, in the order they are made."""
    r = ["--repeats", str(args.repeats)]
    out = []
    if "jaxsph" in args.only:
        drv = [sys.executable, str(DRIVERS / "jaxsph_box.py"), "--chunks", str(args.jaxsph_chunks)]
        out += [("jaxsph", "jaxsph poiseuille f32", drv + ["--dtype", "float32"] + r, None),
                ("jaxsph", "jaxsph poiseuille f64", drv + ["--dtype", "float64"] + r, None)]
        if jaxsph_has_leapfrog():
            out.append(("jaxsph", "jaxsph poiseuille f32 leapfrog",
                        drv + ["--dtype", "float32", "--integrator", "leapfrog"] + r, None))
        out.append(("jaxsph", "jaxsph channel f32",
                    drv + ["--scene", "channel", "--dtype", "float32"] + r, None))
    if "jax-sph" in args.only and "jax-sph" in pythons:
        drv = [pythons["jax-sph"], str(DRIVERS / "jax_sph_tgv.py"), "--nx", str(args.nx),
               "--steps", str(args.jax_sph_steps)] + r
        out += [("jax-sph", "jax-sph tgv f32", drv + ["--dtype", "float32"], None),
                ("jax-sph", "jax-sph tgv f64", drv + ["--dtype", "float64"], None)]
    if "pysph" in args.only and "pysph" in pythons:
        drv = [pythons["pysph"], str(DRIVERS / "pysph_tgv.py"), "--nx", str(args.nx),
               "--steps", str(args.pysph_steps)] + r
        out += [("pysph", "PySPH tgv f64 OpenMP", drv + ["--openmp"],
                 {"OMP_NUM_THREADS": str(args.threads)}),
                ("pysph", "PySPH tgv f64 serial", drv, {"OMP_NUM_THREADS": "1"})]
    return out


def jaxsph_has_leapfrog() -> bool:
    """Whether this checkout's `Config` has an `integrator` field (asked in a subprocess)."""
    probe = ("import dataclasses; from jaxsph.state import Config; "
             "print('integrator' in {f.name for f in dataclasses.fields(Config)})")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         cwd=HERE.parent, timeout=300)
    return res.stdout.strip() == "True"


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "usable": len(os.sched_getaffinity(0)),
        "memory_gib": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1),
    }


def rate_rows(results: list[dict]) -> list[dict]:
    """Table rows with rates and ratios to the jaxsph Poiseuille predictor-corrector reference."""
    refs = {}
    for r in results:
        if r.get("error") is None and r["label"].startswith("jaxsph poiseuille") \
                and "leapfrog" not in r["label"]:
            refs[r["dtype"]] = r
    rows = []
    for r in results:
        row = {"label": r["label"], "code": r.get("code", r["label"].split()[0])}
        if r.get("error") is not None:
            row["error"] = r["error"]
            rows.append(row)
            continue
        n, evals = r["n_particles"], r["force_evals_per_step"]
        per_step = n / r["seconds_per_step"]
        row.update(
            version=r["version"], workload=r["workload"], n_particles=n, kernel=r["kernel"],
            h_over_dp=r["h_over_dp"], integrator=r["integrator"], solver=r.get("solver", ""),
            dtype=r["dtype"], threads=r["threads"], force_evals_per_step=evals,
            ms_per_step=1e3 * r["seconds_per_step"],
            spread_ms=(f"{1e3 * min(r['seconds_per_step_all']):.2f}-"
                       f"{1e3 * max(r['seconds_per_step_all']):.2f}"),
            particle_steps_per_s=per_step, particle_evals_per_s=per_step * evals,
            steps_timed=r["steps"], repeats=r["repeats"], compile_s=r["compile_s"],
            load_before=r["load_before"], load_after=r["load_after"], check=r.get("check", ""),
            check_ok=r.get("check_ok"), cpu_over_wall=r.get("cpu_over_wall"),
        )
        ref = refs.get(r["dtype"])
        if ref is not None:
            ref_step = ref["n_particles"] / ref["seconds_per_step"]
            row["ratio_per_step"] = per_step / ref_step
            row["ratio_per_eval"] = per_step * evals / (ref_step * ref["force_evals_per_step"])
            row["reference"] = ref["label"]
        rows.append(row)
    return rows


def fmt(row, key, spec):
    v = row.get(key)
    return "-" if v is None else format(v, spec)


def check_word(row) -> str:
    """'ok' when the run's physics check passed (see each driver), else 'FAILED'."""
    return {True: "ok", False: "FAILED"}.get(row.get("check_ok"), "-")


def print_table(rows):
    head = (f"{'run':<32} {'N':>6} {'prec':>7} {'evals':>5} {'ms/step':>8} {'p-steps/s':>10} "
            f"{'p-evals/s':>10} {'x step':>7} {'x eval':>7} {'load':>9} check")
    print("\n" + head + "\n" + "-" * len(head))
    for r in rows:
        if "error" in r:
            print(f"{r['label']:<32} FAILED: {r['error']}")
            continue
        print(f"{r['label']:<32} {r['n_particles']:>6d} {r['dtype']:>7} "
              f"{r['force_evals_per_step']:>5.2f} {r['ms_per_step']:>8.2f} "
              f"{r['particle_steps_per_s']:>10.3e} {r['particle_evals_per_s']:>10.3e} "
              f"{fmt(r, 'ratio_per_step', '7.2f'):>7} {fmt(r, 'ratio_per_eval', '7.2f'):>7} "
              f"{r['load_before']:>4.1f}-{r['load_after']:<4.1f} {check_word(r)}")


CSV_FIELDS = ["label", "code", "version", "workload", "n_particles", "kernel", "h_over_dp",
              "integrator", "solver", "dtype", "threads", "force_evals_per_step", "ms_per_step",
              "spread_ms", "particle_steps_per_s", "particle_evals_per_s", "ratio_per_step",
              "ratio_per_eval", "reference", "steps_timed", "repeats", "compile_s",
              "load_before", "load_after", "cpu_over_wall", "check", "check_ok", "error"]


def write_csv(rows, path):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def write_md(rows, path, *, command, mach, started, uptime_before, uptime_after):
    ok = [r for r in rows if "error" not in r]
    lines = [
        "# Step throughput of jaxsph against jax-sph and PySPH",
        "",
        f"`{command}`, started {started}.",
        "",
        f"Machine: {mach['cpu']}, {mach['cores']} cores ({mach['usable']} usable), "
        f"{mach['memory_gib']} GiB, {mach['platform']}. Shared with other work: "
        f"`uptime` before: {uptime_before}; after: {uptime_after}.",
        "",
        "Particle-steps/s = particles x steps / wall time of the timed steps (median of the "
        "repeats; compilation and warm-up excluded). Particle-evals/s multiplies by the force "
        "evaluations per step counted at run time. Ratios are to the jaxsph Poiseuille "
        "predictor-corrector row of the same precision (x step: per step; x eval: per force "
        "evaluation). Check: each run's physics check (Taylor-Green: kinetic energy against "
        "exp(-16 pi^2 nu t) within 5 %; Poiseuille start-up: core velocity against f t within "
        "5 %; channel: mean velocity within 5 % of its start).",
        "",
        "| run | N | precision | threads | force evals / step | ms / step (spread) | "
        "particle-steps/s | particle-evals/s | x jaxsph per step | x jaxsph per eval | load | "
        "check |",
        "| --- | ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for r in ok:
        lines.append(
            f"| {r['label']} | {r['n_particles']} | {r['dtype']} | {r['threads']} | "
            f"{r['force_evals_per_step']:.3g} | {r['ms_per_step']:.2f} ({r['spread_ms']}) | "
            f"{r['particle_steps_per_s']:.3g} | {r['particle_evals_per_s']:.3g} | "
            f"{fmt(r, 'ratio_per_step', '.2f')} | {fmt(r, 'ratio_per_eval', '.2f')} | "
            f"{r['load_before']:.1f} to {r['load_after']:.1f} | {check_word(r)} |")
    lines += ["", "What each run is:", ""]
    for r in ok:
        lines.append(
            f"- **{r['label']}** ({r['code']} {r['version']}): {r['workload']}; {r['kernel']}, "
            f"h = {r['h_over_dp']} d_p; {r['solver']}; {r['integrator']}; {r['dtype']}; "
            f"{r['threads']}. {r['steps_timed']} steps x {r['repeats']} repeats, compile/setup "
            f"{r['compile_s']:.0f} s. Check: {r['check']}.")
    failed = [r for r in rows if "error" in r]
    if failed:
        lines += ["", "Failures:", ""]
        lines += [f"- **{r['label']}**: {r['error']}" for r in failed]
    Path(path).write_text("\n".join(lines) + "\n")


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=Path, default=Path("~/.cache/jaxsph-peers").expanduser(),
                    help="folder of the peers' virtual environments (outside the repository)")
    ap.add_argument("--only", nargs="+", default=["jaxsph", "jax-sph", "pysph"],
                    choices=["jaxsph", "jax-sph", "pysph"], help="codes to run")
    ap.add_argument("--python310", default=None, help="Python 3.10 for jax-sph's venv")
    ap.add_argument("--nx", type=int, default=100, help="Taylor-Green particles per side")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported")
    ap.add_argument("--jax-sph-steps", type=int, default=100, help="jax-sph steps per repeat")
    ap.add_argument("--pysph-steps", type=int, default=100,
                    help="PySPH steps per repeat (its WCSPH loses the vortex after ~330 steps)")
    ap.add_argument("--jaxsph-chunks", type=int, default=4,
                    help="jaxsph chunks of 30 steps per repeat")
    ap.add_argument("--threads", type=int, default=2, help="OpenMP threads of PySPH")
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder of peers.csv, peers.md")
    ap.add_argument("--wait-load", type=float, default=0.0,
                    help="before the runs, wait until the 1-minute load average is below this "
                         "(0: don't wait), at most --wait-max-s seconds")
    ap.add_argument("--wait-max-s", type=float, default=600.0)
    args = ap.parse_args(argv)

    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    command = "python benchmarks/peers.py" + "".join(
        f" {shlex.quote(a)}" for a in (sys.argv[1:] if argv is None else argv))
    mach = machine()
    print(f"machine: {mach}\n{uptime()}", flush=True)

    pythons, failures = {}, []
    if "jax-sph" in args.only:
        try:
            py310 = find_python310(args.python310)
            pythons["jax-sph"] = str(ensure_env(
                name="jax-sph", base_python=py310, envs=args.envs, install=install_jax_sph,
                probe="import jax_sph.solver, jax_sph.partition, jax_sph.integrator"))
        except Exception as e:  # noqa: BLE001 - any install failure is reported, not fatal
            failures.append({"label": "jax-sph (install)", "code": "jax-sph",
                             "error": f"install failed: {e}"})
    if "pysph" in args.only:
        try:
            pythons["pysph"] = str(ensure_env(
                name="pysph", base_python=sys.executable, envs=args.envs, install=install_pysph,
                probe="import pysph.examples.taylor_green, compyle"))
        except Exception as e:  # noqa: BLE001
            failures.append({"label": "PySPH (install)", "code": "pysph",
                             "error": f"install failed: {e}"})
    for f in failures:
        print(f"--- {f['label']}: {f['error']}", flush=True)

    deadline = time.monotonic() + args.wait_max_s
    while args.wait_load > 0 and load() >= args.wait_load and time.monotonic() < deadline:
        print(f"load {load():.2f} >= {args.wait_load}; waiting ...", flush=True)
        time.sleep(20)
    uptime_before = uptime()
    results = [run_driver(label, cmd, env) for _, label, cmd, env in cases(args, pythons)]
    uptime_after = uptime()
    rows = rate_rows(results) + failures
    print_table(rows)
    print(f"\n{uptime_after}")

    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, args.out / "peers.csv")
    write_md(rows, args.out / "peers.md", command=command, mach=mach, started=started,
             uptime_before=uptime_before, uptime_after=uptime_after)
    print(f"wrote {args.out / 'peers.csv'} and {args.out / 'peers.md'}")


if __name__ == "__main__":
    main()
