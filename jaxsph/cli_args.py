"""The command line's arguments: `jaxsph run`, `jaxsph calibrate` and `jaxsph predict` (the
project's spec/cli.md; jaxsph/cli.py runs them).
"""

from __future__ import annotations

import argparse


def _add_physics_options(p):
    p.add_argument("--dp", type=float, default=None,
                   help="particle spacing d_p in m (run default 0.004, the CPU-friendly coarse "
                        "setting; the reference study used 0.002)")
    p.add_argument("--sphere-diameter", type=float, default=0.024,
                   help="bed sphere diameter d_s in m (default 0.024)")
    p.add_argument("--turbulence", default="mixing-length",
                   choices=["mixing-length", "smagorinsky", "none"],
                   help="eddy-viscosity model (default mixing-length, Eq. 8)")
    p.add_argument("--datum", default="crest", choices=["crest", "bed"],
                   help="where --depth H (and a profile's z) is measured from: the sphere crests"
                        " (default; the zero-velocity plane lies R_d below them, so the model is"
                        " H + R_d deep) or the zero-velocity plane itself (the model is H deep)."
                        " The flume tests' H is read the same way (jaxsph/datum.py)")
    p.add_argument("--datum-offset", type=float, default=0.0,
                   help="with --datum crest: the data's datum lies this far below the crests, in"
                        " m (a displacement height, e.g. 0.006; default 0: the crests)")


def _add_law_options(p, what: str) -> None:
    p.add_argument("--law", default=None, metavar="FILE", help=f"law.json of `jaxsph calibrate"
                   f" --law`: {what}")
    p.add_argument("--force-law", action="store_true",
                   help="use the law even for another d_s, datum or d_p than it was fitted with")


def _add_predict_parser(sub) -> None:
    p = sub.add_parser("predict", help="U and the profile of a flow from a roughness law, or"
                                       " the normal depth of a discharge (seconds)")
    p.add_argument("--depth", type=float, help="flow depth H in m above the datum")
    p.add_argument("--discharge", type=float,
                   help="instead of --depth, the discharge per unit width q in m^2/s: gives the"
                        " normal depth")
    p.add_argument("--slope", type=float, help="bed slope S0 (dimensionless)")
    p.add_argument("--sphere-diameter", type=float, default=0.024,
                   help="bed sphere diameter d_s in m (default 0.024; the law's must match)")
    p.add_argument("--datum", default="crest", choices=["crest", "bed"],
                   help="where H is measured from (default crest; the law's must match)")
    p.add_argument("--datum-offset", type=float, default=0.0,
                   help="with --datum crest: the datum's depth below the crests in m")
    p.add_argument("--dp", type=float, default=None,
                   help="d_p in m the prediction is for (default: the law's own)")
    _add_law_options(p, "default: the shipped column law, jaxsph/data/law.json")
    p.add_argument("--out", default=None, help="CSV to write (default predict_H<H>_S<S0>.csv)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxsph", description=(
        "Differentiable 2D SPH for turbulent open-channel flow over rough beds, and automatic "
        "calibration of the roughness height R_d."))
    sub = parser.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one flume test, any channel, or all twelve tests")
    r.add_argument("test_id", nargs="?", help="flume test id, e.g. S004H50")
    r.add_argument("--all", action="store_true", help="the twelve tests as one vmapped batch")
    r.add_argument("--depth", type=float, help="flow depth H in m above the datum (--datum; with"
                                               " --slope, any channel)")
    r.add_argument("--slope", type=float, help="bed slope S0 (dimensionless)")
    r.add_argument("--rd", type=float, default=None,
                   help="roughness height R_d in m (default: the test's shipped calibrated"
                        " value: for a periodic 2D run at d_p = 4 mm with the consistent scheme"
                        " the 2D solver's own (jaxsph/data/calibrated_2d.json, from `jaxsph"
                        " calibrate --model sph`), else the lattice column's"
                        " (jaxsph/data/calibrated.json); else d_s / 2)")
    _add_physics_options(r)
    r.add_argument("--boundary", default="periodic", choices=["periodic", "inflow-outflow"],
                   help="streamwise ends (default periodic, enough for a uniform flow)")
    r.add_argument("--time", type=float, default=None,
                   help="simulated time in s (default 2; with --fidelity auto choosing the 2D"
                        " solver, the measured run's)")
    r.add_argument("--average-from", type=float, default=None,
                   help="start of the averaging window in s (default: half of --time)")
    r.add_argument("--cfl", type=float, default=None,
                   help="Courant number C (default 0.25; see --integrator)")
    r.add_argument("--integrator", default=None, choices=["predictor-corrector", "leapfrog"],
                   help="time stepping: the spec's predictor-corrector (default; stable to C ="
                        " 0.5) or kick-drift-kick leapfrog (one rate evaluation per step, stable"
                        " to C = 1); both measured in benchmarks/")
    r.add_argument("--scheme", default=None, choices=["consistent", "k17"],
                   help="2D scheme: consistent (default: corrected pressure and velocity"
                        " gradients, surface ghosts, density diffusion, shifting, an"
                        " extrapolated bed, and with inflow/outflow ends buffers that read the"
                        " fluid inside the opposite end; spec section 10, docs/results.md) or"
                        " k17, the reference study's scheme and inflow/outflow method")
    r.add_argument("--length", type=float, default=None,
                   help="periodic channel length L in units of the depth H (default 4)")
    r.add_argument("--columns", type=int, default=None,
                   help="instead of --length, the periodic channel length in particle columns,"
                        " L = COLUMNS x d_p (10 suffice for a uniform flow: docs/results.md)")
    r.add_argument("--sound-speed", type=float, default=16.0,
                   help="numerical sound speed c_0 in m/s (default 16)")
    r.add_argument("--init", default=None, choices=["rest", "log-law", "column"],
                   help="initial velocity: at rest, the log law, or the reduced column model's "
                        "steady profile (default log-law; with --fidelity auto choosing the 2D"
                        " solver, column, as measured)")
    r.add_argument("--fidelity", default="sph", choices=["auto", "column", "lattice", "sph"],
                   help="model level: 2D particles (sph, default), a reduced 1D column model, or"
                        " auto: the cheapest measured level and d_p within --tolerance")
    r.add_argument("--tolerance", type=float, default=0.05,
                   help="--fidelity auto: largest acceptable relative error of U at a fixed R_d"
                        " against the converged model, the continuum column (measured:"
                        " jaxsph/data/fidelity.json; default 0.05)")
    r.add_argument("--out", default=None, help="HDF5 file to write (default run_<id>.h5)")
    r.add_argument("--resume", default=None, help="continue an interrupted run from its file")
    r.add_argument("--dtype", default="float32", choices=["float32", "float64"],
                   help="floating-point precision (default float32)")
    _add_law_options(r, "with --depth/--slope and no --rd: the law file R_d comes from"
                        " (default: the shipped 2D law, jaxsph/data/law_2d.json)")
    r.add_argument("--no-figures", action="store_true", help="skip the figures")
    r.add_argument("--quiet", action="store_true", help="no progress bar")

    _add_predict_parser(sub)
    c = sub.add_parser("calibrate", help="fit R_d to measured profiles or bulk velocities")
    c.add_argument("--tests", default=None, help="comma-separated test ids (default: all twelve)")
    c.add_argument("--profile", default=None,
                   help="a measured profile: CSV with header z,u (m above the datum, see"
                        " --datum; m/s) or HDF5 with datasets z and u")
    c.add_argument("--depth", type=float, help="flow depth H in m above the datum (with"
                                               " --profile)")
    c.add_argument("--slope", type=float, help="bed slope S0 (with --profile)")
    c.add_argument("--model", default=None, choices=["continuum", "column", "lattice", "sph"],
                   help="model level (default lattice: the SPH sums on a frozen lattice)")
    c.add_argument("--fidelity", default=None, choices=["auto"],
                   help="auto: the cheapest measured model level and d_p within --tolerance")
    c.add_argument("--tolerance", type=float, default=0.05,
                   help="--fidelity auto: largest acceptable relative error of the calibrated"
                        " R_d against the converged model, the resolution ladder's d_p -> 0"
                        " limit (measured: jaxsph/data/fidelity.json; default 0.05)")
    c.add_argument("--method", default=None, choices=["sweep", "gradient", "multifidelity"],
                   help="vectorised sweep with refinement, gradient descent (with --model sph:"
                        " Newton steps on the 2D runs' own forward-mode dU/dR_d), or (--model"
                        " sph) the multi-fidelity search that corrects the lattice column with a"
                        " few 2D stages (default: sweep; multifidelity with --model sph)")
    c.add_argument("--loss", default=None, choices=["mae", "bulk"],
                   help="velocity MAE against the profile, or the bulk-velocity error (default:"
                        " what was measured: bulk for the flume tests, whose only measured"
                        " velocity is U and whose profiles are reconstructed; mae for a"
                        " --profile)")
    _add_physics_options(c)
    g = c.add_argument_group("2D runs (--model sph)")
    g.add_argument("--time", type=float, default=8.0,
                   help="simulated seconds of each 2D run from the column start (default 8:"
                        " from the column start the 2D flow relaxes by 0.04 to 0.5 %% with"
                        " e-folding times of 2 to 13 s, and --asymptote estimates the rest;"
                        " docs/results.md)")
    g.add_argument("--window", type=float, default=4.0,
                   help="the last WINDOW seconds of each run are averaged (default 4)")
    g.add_argument("--asymptote", action=argparse.BooleanOptionalAction, default=True,
                   help="correct each run's averages to the asymptote of its fitted"
                        " exponential relaxation and widen the R_d interval by the fit's"
                        " uncertainty (default on)")
    g.add_argument("--sound-speed", type=float, default=None, dest="sound_speed_2d",
                   metavar="C0",
                   help="c_0 of the 2D runs in m/s (default: max(6 m/s, 10 u_max) of each"
                        " bucket's column starts); at any c_0 below 16 m/s the bed-normal gravity"
                        " is scaled by (c_0 / 16)^2 to keep the hydrostatic compression, and the"
                        " flow, of 16 m/s (docs/results.md, the 2D calibration's cost)")
    g.add_argument("--members", type=int, default=3,
                   help="realisations per R_d, differing by a tiny initial displacement"
                        " (default 3)")
    g.add_argument("--columns", type=int, default=10,
                   help="periodic channel length of the 2D runs in particle columns, L ="
                        " COLUMNS x d_p (default 10: a uniform flow needs no longer channel;"
                        " measured against L = 2 H in docs/results.md)")
    g.add_argument("--length", type=float, default=None,
                   help="instead of --columns, the periodic channel length L / H")
    g.add_argument("--max-stages", type=int, default=4,
                   help="2D stages at most of the multi-fidelity search (default 4)")
    g.add_argument("--resume", default=None, metavar="DIR",
                   help="continue an interrupted 2D calibration from its output folder")
    c.add_argument("--resolution", action=argparse.BooleanOptionalAction, default=True,
                   help="also calibrate the lattice column at d_p = 4, 3, 2 and 1 mm and the"
                        " continuum column, and report each R_d's resolution interval, its"
                        " extrapolation to d_p -> 0 and its value under the other --datum"
                        " (resolution.csv, rd_vs_dp.png; about a minute on a CPU; default on)")
    from calibration import law_cli

    law_cli.add_options(c)
    c.add_argument("--out", default="calibration_out", help="output folder (default "
                                                            "calibration_out)")
    c.add_argument("--quiet", action="store_true")
    from jaxsph import distributed

    for p in (r, c):
        distributed.add_options(p)
    return parser
