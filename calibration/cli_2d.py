"""`jaxsph calibrate --model sph`: the 2D calibration from the command line (its settings, its
output folder and --resume, the column's and the continuum's R_d beside it).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from calibration.cli import EXIT_OK, BadInput, _say, _say_intervals, annotate, resolution_ladder
from calibration.outputs import meaning, table, write_outputs, write_profiles_2d, write_resolution


def settings_2d(args):
    from calibration.ensemble import EnsembleSettings

    dp = args.dp if args.dp is not None else 0.004
    s = EnsembleSettings(dp=dp, duration=args.time, window=args.window, members=args.members,
                         sound_speed=args.sound_speed_2d, asymptote=args.asymptote,
                         columns=None if args.length is not None else args.columns,
                         length_over_h=2.0 if args.length is None else args.length,
                         turbulence=args.turbulence)
    try:
        s.check()
    except ValueError as e:
        raise BadInput(f"{e} (--dp, --time, --window, --members, --columns, --length,"
                       " --sound-speed)") from None
    if args.max_stages < 1:
        raise BadInput(f"--max-stages {args.max_stages}: need at least one 2D stage")
    return s


def sound(settings) -> str:
    """How the 2D runs' sound speed and bed-normal gravity are chosen, in words."""
    from calibration import ensemble

    c = (f"c_0 = max({ensemble.SOUND_SPEED_FLOOR:g} m/s, {ensemble.MACH_FACTOR:g} u_max) per bucket"
         if settings.sound_speed is None else f"c_0 = {settings.sound_speed:g} m/s")
    if settings.compression_sound_speed is None:
        return c + " with full gravity"
    return (c + f", the bed-normal gravity scaled to keep the hydrostatic compression of"
                f" c_0 = {settings.compression_sound_speed:g} m/s")


def calibrate_2d(args, profiles, notes) -> int:
    """`--model sph`: the 2D calibration of calibration/calibrate2d.py (any of its three methods),
    with checkpoints under OUT/2d and --resume OUT."""
    from calibration import analysis, calibrate2d, fit, plots
    from calibration.corrected import low_fidelity

    settings = settings_2d(args)
    column = low_fidelity(settings, profiles)
    try:
        column.check(profiles)  # (at least MIN_ROWS particle rows over every depth)
    except ValueError as e:
        raise BadInput(str(e)) from None
    if len({p.sphere_diameter for p in profiles}) > 1:
        raise BadInput("the profiles of one 2D calibration must share the sphere diameter")
    out = args.resume or args.out or "calibration_out"
    workdir = os.path.join(out, "2d")
    if args.resume:
        if not os.path.isdir(workdir):
            raise BadInput(f"--resume {args.resume}: no interrupted 2D calibration there (no"
                           f" {workdir}); pass the --out folder of the earlier run")
    elif os.path.isdir(workdir) and any(f.endswith(".h5") for _, _, fs in os.walk(workdir)
                                        for f in fs):
        raise BadInput(f"{workdir} holds the runs of an earlier 2D calibration; continue it with"
                       f" --resume {out}, or choose another --out")
    try:
        os.makedirs(workdir, exist_ok=True)
    except OSError as e:
        raise BadInput(f"cannot create the output folder {out!r}: {e}") from None
    for n in notes:
        _say(args, n)
    _say(args, f"calibrating {len(profiles)} profile(s) with the 2D particle solver: method"
               f" {args.method}, loss {args.loss}, d_p = {settings.dp} m, {settings.members}"
               f" members, {settings.duration:g} s runs averaged over the last"
               f" {settings.window:g} s" + (" corrected to their fitted asymptote" if
                                            settings.asymptote else "")
               + ", L = " + (f"{settings.columns} d_p" if settings.columns
                             else f"{settings.length_over_h:g} H") + ", " + sound(settings))
    log = None if args.quiet else (lambda *m: print(*m, flush=True))
    t0, c0 = time.perf_counter(), time.process_time()
    col = fit.sweep(column, profiles, loss=args.loss)
    rd0 = [c.rd for c in col]
    from calibration.models import ColumnModel, column_depth
    from jaxsph.columns import ColumnConfig

    continuum = fit.sweep(ColumnModel(ColumnConfig(
        model="continuum", dp=0.002, turbulence=args.turbulence,
        max_depth=column_depth(profiles))), profiles, loss=args.loss)
    try:
        # one path for every 2D method
        results = calibrate2d.calibrate(profiles, settings, method=args.method, loss=args.loss,
                                        max_stages=args.max_stages, workdir=workdir, log=log,
                                        rd0=rd0)
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with the same options and --resume {out}",
              file=sys.stderr)
        return 1
    res = None
    if args.resolution:
        res = resolution_ladder(args, profiles, dp=settings.dp, scheme=settings.scheme,
                                near_bed=settings.near_bed(),
                                known={settings.dp: [c.rd for c in col]},
                                continuum=[c.rd for c in continuum])
        annotate(args, profiles, results, res, dp=settings.dp, scheme=settings.scheme,
                 near_bed=settings.near_bed(), other=None)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    write_profiles_2d(results, os.path.join(out, "profiles_2d.csv"))
    study = analysis.fit_study(results)
    study["column_vs_2d"] = [
        {"test_id": r.profile.test_id, "R_d_column": c.rd, "R_d_continuum": cc.rd,
         "R_d_2d": r.rd, "R_d_lo": r.extra["R_d_lo"], "R_d_hi": r.extra["R_d_hi"],
         "ratio": r.rd / c.rd, "ratio_continuum": r.rd / cc.rd,
         "mae_u_column": c.metrics["mae_u"], "mae_u_continuum": cc.metrics["mae_u"],
         "mae_u_2d": r.metrics["mae_u"]}
        for r, c, cc in zip(results, col, continuum, strict=True)]
    study["column_vs_2d_note"] = (
        "R_d_column: the mirrored lattice column at the 2D runs' d_p (the 2D scheme's own 1D"
        " reduction, the search's cheap model); R_d_continuum: the finite-volume column (2 mm"
        " cells), free of the particle lattice's discretisation")
    study["settings"] = {"model": "sph", "method": args.method, "loss": args.loss,
                         **meaning(profiles, args.loss), **dataclasses.asdict(settings),
                         "max_stages": args.max_stages,
                         "sphere_diameter": args.sphere_diameter, "wall_seconds": wall,
                         "cpu_seconds": cpu, "stages_mean": float(np.mean(
                             [r.extra["stages"] for r in results])),
                         "references": sorted({p.reference for p in profiles})}
    figs = write_outputs(out, profiles, results, study)
    figs.append(plots.column_vs_2d(results, col, os.path.join(out, "column_vs_2d.png"),
                                   continuum=continuum))
    if res is not None:
        figs.append(write_resolution(out, res, results))
    _say(args, table(results))
    _say_intervals(args, results)
    for r in results:
        _say(args, f"{r.profile.test_id}: R_d = {1e3 * r.rd:.3f} mm (members"
                   f" {1e3 * r.extra['R_d_lo']:.3f} .. {1e3 * r.extra['R_d_hi']:.3f}), U ="
                   f" {r.metrics['U_model']:.4f} +- {r.extra['U_spread']:.4f} m/s; {r.note}")
    _say(args, "R_d [mm] of the continuum column / the mirrored lattice column / the 2D solver:")
    for v in study["column_vs_2d"]:
        _say(args, f"  {v['test_id']:>9} {1e3 * v['R_d_continuum']:7.3f}"
                   f" {1e3 * v['R_d_column']:7.3f} {1e3 * v['R_d_2d']:7.3f}  (2D / lattice"
                   f" {v['ratio']:.3f}, 2D / continuum {v['ratio_continuum']:.3f})")
    _say(args, f"wrote {os.path.join(out, 'calibration.csv')}, {os.path.join(out, 'fit.json')},"
               f" {len(figs)} figures  (wall {wall:.0f} s, CPU {cpu:.0f} s)")
    return EXIT_OK
