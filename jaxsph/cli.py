"""Command line: `jaxsph run` and `jaxsph calibrate` (see the project's spec/cli.md).

Exit codes: 0 success; 2 bad input (the message says what to change); 3 the run became unstable
(the message says step, time and cause); 1 anything else.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from jaxsph.cli_args import build_parser

EXIT_OK, EXIT_ERROR, EXIT_BAD_INPUT, EXIT_UNSTABLE = 0, 1, 2, 3


class BadInput(ValueError):
    """An error in what the user asked for; reported without a traceback, exit code 2."""


def _run(args) -> int:
    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxsph import cases
    from jaxsph.runner import ChannelSpec, run_channels

    _check_run_options(args)
    datum = parse_datum(args)
    chosen = [bool(args.all), args.test_id is not None, args.depth is not None]
    if sum(chosen) != 1:
        raise BadInput("give exactly one of: a TEST_ID (e.g. S004H50), --all, or --depth H "
                       "--slope S0")
    rd = args.rd
    if args.all:
        specs = [ChannelSpec.from_case(c.test_id, rd=_default_rd(c.test_id, rd, args),
                                       datum=datum) for c in cases.flume_cases()]
        name = "all"
    elif args.test_id is not None:
        try:
            cases.get_case(args.test_id)
        except ValueError as e:
            raise BadInput(str(e)) from None
        specs = [ChannelSpec.from_case(args.test_id, rd=_default_rd(args.test_id, rd, args),
                                       datum=datum)]
        name = specs[0].test_id
    else:
        if args.slope is None:
            raise BadInput("--depth needs --slope too (e.g. --depth 0.05 --slope 0.004)")
        specs = [ChannelSpec(depth=args.depth, slope=args.slope,
                             rd=args.sphere_diameter / 2 if rd is None else rd,
                             datum=datum.reference, datum_offset=datum.offset)]
        name = f"H{args.depth:g}_S{args.slope:g}"
    print(datum.describe())
    if args.fidelity == "auto":
        from jaxsph import fidelity

        try:
            choice = fidelity.choose(args.tolerance, dp=args.dp,
                                     depth=min(s.depth for s in specs))
        except fidelity.FidelityError as e:
            raise BadInput(str(e)) from None
        print(fidelity.describe(choice))
        args.fidelity, args.dp = fidelity.RUN_NAMES[choice.level], choice.dp
        if choice.integrator is not None:
            _run_as_measured(args, choice)
    dp = 0.004 if args.dp is None else args.dp
    duration = 2.0 if args.time is None else args.time
    init = args.init or "log-law"
    cfg_kw = {"cfl": 0.25 if args.cfl is None else args.cfl, "sound_speed": args.sound_speed}
    if args.integrator not in (None, "predictor-corrector"):  # (the default is left out of the
        cfg_kw["integrator"] = args.integrator  # inputs, so that older run files still resume)
    scheme = args.scheme or "consistent"
    if args.boundary == "periodic" or scheme != "k17":  # (open channels had only k17 before
        cfg_kw["scheme"] = scheme  # issue 15: left out of their inputs, so that their older run
        # files still resume with --scheme k17)
    if (rd is None and args.fidelity == "sph" and args.boundary == "periodic"
            and (args.all or args.test_id is not None)):
        # the default R_d of a 2D run: the 2D solver's own calibration where one was made at this
        # d_p and scheme, else the column's (spec choice: calibrated value, else d_s / 2)
        import dataclasses

        specs = [dataclasses.replace(s, rd=_default_rd(s.test_id, None, args, dp=dp,
                                                        scheme=scheme)) for s in specs]
        print(f"R_d: {cases.calibrated_source(dp=dp, scheme=scheme, datum=datum)} (--rd sets"
              " another)")
    if rd is None and args.depth is not None:  # a flow not measured: R_d from the law
        import dataclasses

        from calibration.predict import LawError, law_rd_for_run
        from jaxsph.scenes import check_channel

        s0 = specs[0]
        try:  # the channel's own checks speak first (a negative depth is not the law's error)
            check_channel(depth=s0.depth, slope=s0.slope, rd=s0.rd, dp=dp,
                          sphere_diameter=args.sphere_diameter, length=4.0 * s0.depth,
                          datum=datum)
        except ValueError as e:
            raise BadInput(str(e)) from None
        level = "sph" if args.fidelity == "sph" else "column"
        try:
            specs = [dataclasses.replace(s0, rd=law_rd_for_run(args, s0, dp, level))]
        except LawError as e:
            raise BadInput(str(e)) from None
    length = 4.0 if args.length is None else args.length
    for opt in ("length", "columns"):
        if getattr(args, opt) is not None and args.boundary != "periodic":
            raise BadInput(f"--{opt} sets the periodic channel's length; the inflow-outflow"
                           f" channel has its own layout, so drop --{opt}")
    if args.length is not None and args.columns is not None:
        raise BadInput("give the periodic channel's length once: --length (L / H) or --columns"
                       " (L / d_p), not both")
    out = args.out or f"run_{name}.h5"
    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    if args.fidelity in ("column", "lattice"):
        from jaxsph.runner import run_columns

        try:
            res = run_columns(specs, model=args.fidelity, dp=dp, turbulence=args.turbulence,
                              sphere_diameter=args.sphere_diameter, out=_written(out),
                              scheme=scheme)
        except ValueError as e:
            raise BadInput(str(e)) from None
        _print_table(res["summaries"], name)
        print(f"wrote {out}  ({res['wall']:.2f} s wall, {args.fidelity} model)")
        return EXIT_OK
    try:
        res = run_channels(
            specs, dp=dp, duration=duration, average_from=args.average_from,
            sphere_diameter=args.sphere_diameter, init=init, turbulence=args.turbulence,
            boundary=args.boundary, cfg_kw=cfg_kw, out=_written(out), resume=args.resume,
            dtype=dtype, quiet=args.quiet, length_over_h=length, columns=args.columns,
        )
    except (ValueError, FileNotFoundError) as e:
        raise BadInput(str(e)) from None
    rows = res["summaries"]
    _print_table(rows, name)
    print(f"wrote {out}  ({res['wall']:.1f} s wall)")
    if not args.no_figures:
        from jaxsph import plots

        figs = plots.run_figures(res, os.path.splitext(out)[0])
        print("figures: " + ", ".join(figs))
    from jaxsph import status

    bad = [s for s in rows if s["flags"] & status.UNSTABLE]
    if bad:
        s = bad[0]
        print(f"error: {s['test_id'] or name} became unstable at step {s['fail_step']}, "
              f"t = {s['fail_time']:.4g} s: {s['status']}. Try a smaller --cfl or a larger "
              f"--sound-speed; the state before the failure is in {out}.", file=sys.stderr)
        return EXIT_UNSTABLE
    return EXIT_OK


def parse_datum(args):
    """The `Datum` of --datum and --datum-offset; BadInput (exit 2) for a bad one."""
    from jaxsph.datum import Datum

    try:
        datum = Datum(args.datum, args.datum_offset)
        datum.check(args.sphere_diameter)
    except ValueError as e:
        raise BadInput(f"{e} (--datum {args.datum}, --datum-offset {args.datum_offset:g})"
                       ) from None
    return datum


def _positive(value, flag, example) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise BadInput(f"{flag} {value:g} must be a positive number (e.g. {flag} {example})")


def _check_run_options(args) -> None:
    """Each number and file of `jaxsph run` on its own, with its own message, before anything is
    built or compiled (the channel's geometry is checked by scenes.check_channel)."""
    if args.time is not None and not (np.isfinite(args.time) and args.time > 0):
        raise BadInput(f"--time {args.time:g}: the simulated time must be a positive duration in"
                       " s (e.g. --time 40)")
    if args.average_from is not None:
        if not (np.isfinite(args.average_from) and args.average_from >= 0):
            raise BadInput(f"--average-from {args.average_from:g}: the averaging window must"
                           " start at a time >= 0 s (e.g. --average-from 20)")
        end = 2.0 if args.time is None else args.time
        if args.average_from >= end:
            raise BadInput(f"--average-from {args.average_from:g} s is not inside the run of"
                           f" {end:g} s; choose it below --time")
    _positive(args.dp, "--dp", "0.004")
    _positive(args.sphere_diameter, "--sphere-diameter", "0.024")
    _positive(args.sound_speed, "--sound-speed", "16")
    _positive(args.tolerance, "--tolerance", "0.05")
    if args.cfl is not None and not (np.isfinite(args.cfl) and 0 < args.cfl <= MAX_CFL):
        raise BadInput(f"--cfl {args.cfl:g} must lie in (0, {MAX_CFL:g}]: the predictor-corrector"
                       " is stable to about 0.5, the leapfrog to about 1 (e.g. --cfl 0.25)")
    if args.rd is not None and not (np.isfinite(args.rd) and args.rd > 0):
        raise BadInput(f"--rd {args.rd:g} must be a positive roughness height in m (e.g."
                       " --rd 0.008)")
    if args.resume is not None:
        from jaxsph import io

        try:
            io.check_run_file(args.resume)
        except (ValueError, FileNotFoundError) as e:
            raise BadInput(f"--resume {e}") from None
    out = args.out
    if out is not None:
        folder = os.path.dirname(os.path.abspath(out))
        if os.path.isdir(out):
            raise BadInput(f"--out {out!r} is a folder; give a file name such as {out}/run.h5")
        if not os.path.isdir(folder):
            raise BadInput(f"--out {out!r}: the folder {folder!r} does not exist; create it first"
                           " (the run would otherwise be lost when it is written)")
        if not os.access(folder, os.W_OK):
            raise BadInput(f"--out {out!r}: the folder {folder!r} is not writable")


MAX_CFL = 2.0  # above this no integrator here is stable; the message says where each one ends


def _run_as_measured(args, choice) -> None:
    """Fills the options the user left unset with how the chosen 2D entry was measured, and
    says which set options differ from it (its error bound then holds less well)."""
    measured = {"scheme": choice.sph_scheme, "integrator": choice.integrator,
                "cfl": choice.cfl, "init": "column", "time": choice.sim_time}
    differs = []
    if choice.columns is None and args.columns is not None:
        differs.append(f"--columns {args.columns} (measured: --length {choice.length_over_h:g})")
    elif choice.columns is None:
        measured["length"] = choice.length_over_h
    elif args.length is None:
        measured["columns"] = choice.columns
    else:
        differs.append(f"--length {args.length} (measured: --columns {choice.columns})")
    if choice.sim_time and choice.window and args.time is None and args.average_from is None:
        measured["average_from"] = choice.sim_time - choice.window
    for key, value in measured.items():
        if value is None:
            continue
        given = getattr(args, key)
        if given is None:
            setattr(args, key, value)
        elif given != value:
            shown = f"{value:g}" if isinstance(value, float) else value
            differs.append(f"--{key.replace('_', '-')} {given} (measured: {shown})")
    if args.boundary != "periodic":
        differs.append(f"--boundary {args.boundary} (measured: periodic)")
    if differs:
        print("note: the error bound was measured otherwise than this run: " + ", ".join(differs))


def _print_table(rows, name):
    print(f"{'test':>10} {'R_d [mm]':>9} {'U_model':>8} {'U_data':>8} {'steady':>6} "
          f"{'uniform':>8}  status")
    for s in rows:
        ud = "-" if s["U_data"] is None else f"{s['U_data']:.4f}"
        un = "-" if s["uniformity"] is None else f"{100 * s['uniformity']:7.2f}%"
        print(f"{s['test_id'] or name:>10} {1e3 * s['rd']:9.2f} {s['U_model']:8.4f} {ud:>8} "
              f"{'yes' if s['steady'] else 'no':>6} {un:>8}  {s['status']}")


def _default_rd(test_id, rd, args, *, dp=None, scheme=None):
    from jaxsph import cases

    if rd is not None:
        return rd
    if test_id is not None:
        stored = cases.calibrated_rd(test_id, dp=dp, scheme=scheme, datum=parse_datum(args))
        if stored is not None:
            return stored
    return args.sphere_diameter / 2


def _calibrate(args) -> int:
    try:
        from calibration.cli import calibrate_main
    except ImportError as e:  # pragma: no cover - the calibration package ships with jaxsph
        print(f"error: the calibration package is not installed ({e})", file=sys.stderr)
        return EXIT_ERROR
    return calibrate_main(args)


SHUTDOWN_WAIT = 60  # [s]
_JOINED = False  # whether this process joined a multi-process run


def start_processes(args) -> None:
    """Joins a multi-process run (JAX's multi-controller runtime: jaxsph/distributed.py) when
    the options, the environment or a cluster manager describe one; BadInput (exit 2) for a
    launch that cannot go ahead. A process other than 0 prints nothing to stdout, shows no
    progress and draws no figures; its outputs go nowhere (`run`) or to a private folder,
    removed at exit (`calibrate`: calibration/outputs.py writes them), so that process 0 writes
    the one set of outputs."""
    from jaxsph import distributed

    if args.command not in ("run", "calibrate"):
        return
    try:
        launch = distributed.launch_of(args)
        # (a process that fails alone waits SHUTDOWN_WAIT s for the others at its exit, then
        # JAX's runtime ends them all; a run that succeeds ends in step: `main`)
        distributed.join(launch, options=distributed.signature(args),
                         shutdown_timeout=SHUTDOWN_WAIT)
    except distributed.LaunchError as e:
        raise BadInput(str(e)) from None
    if launch is None or launch.num_processes < 2:
        return
    global _JOINED
    _JOINED = True
    if launch.process_id == 0:
        return
    args.quiet = True
    if hasattr(args, "no_figures"):
        args.no_figures = True
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - until the process ends
    if args.command == "calibrate":
        _private_outputs(args)


def _written(path):
    """`path`, or None on a process of a multi-process run other than 0 (process 0 writes)."""
    from jaxsph import distributed

    return path if distributed.is_main() else None


def _private_outputs(args) -> None:
    """`calibrate` on a process other than 0: its outputs go to a private folder, whose 2d/
    (the 2D runs' checkpoints, which only process 0 writes) is process 0's, so that every
    process resumes from the same checkpoints and takes the same decisions."""
    import atexit
    import shutil
    import tempfile

    shared = os.path.abspath(args.resume or args.out or "calibration_out")
    if not args.resume:
        try:
            os.makedirs(shared, exist_ok=True)
        except OSError:
            return  # (process 0 will say so: the same outputs, the same error)
    private = tempfile.mkdtemp(prefix="jaxsph_process_")
    atexit.register(shutil.rmtree, private, ignore_errors=True)
    if os.path.isdir(os.path.join(shared, "2d")):
        os.symlink(os.path.join(shared, "2d"), os.path.join(private, "2d"))
    elif args.resume:
        return  # (no checkpoints there: process 0 says so, and so does this process)
    args.out = private
    args.resume = private if args.resume else None


def compilation_cache() -> str | None:
    """Keeps the compiled programs between runs in JAX's persistent cache, under
    $XDG_CACHE_HOME/jaxsph/xla (default ~/.cache/jaxsph/xla), so that a second calibration or
    run of the same shapes skips compilation (measured: a one-test 2D calibration at 5 mm, 79
    CPU-s cold, 29 warm; docs/results.md "The 2D calibration's cost"). Off with
    JAXSPH_COMPILATION_CACHE=0; a JAX_COMPILATION_CACHE_DIR set by the user is JAX's own and
    left alone. Returns the folder used (None: none)."""
    if os.environ.get("JAXSPH_COMPILATION_CACHE", "1") == "0":
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(base, "jaxsph", "xla")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None  # (no writable cache: compile every time, as before)
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    return path


def main(argv=None) -> int:
    code = _main(argv)
    if code == EXIT_OK and _JOINED:  # (the processes leave together, once process 0 has
        from jaxsph import distributed  # written: no wait in JAX's bounded shutdown)

        distributed.barrier("jaxsph done")
    return code


def _main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        start_processes(args)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    compilation_cache()
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "predict":
            from calibration.predict import predict_main

            return predict_main(args)
        return _calibrate(args)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RuntimeError as e:
        from jaxsph.simulate import CapacityRunawayError

        if not isinstance(e, CapacityRunawayError):
            raise
        print(f"error: the run became unstable: {e}", file=sys.stderr)
        return EXIT_UNSTABLE
    except KeyboardInterrupt:
        print("\ninterrupted; resume with --resume FILE (the last checkpoint is kept)",
              file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
