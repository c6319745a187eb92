"""`--fidelity auto`: the cheapest model level and resolution whose measured error is small enough.

The error bounds are measured, not assumed: `benchmarks/speed_accuracy.py --report` writes
`jaxsph/data/fidelity.json`, one entry per (model level, d_p, L/H, time-stepping scheme) with its
CPU cost per test and its error, the largest relative difference of the depth-mean velocity from
the finest steady 2D result over the tests both were run on. `choose` picks, among the entries a
command can build, the cheapest whose error is within the user's tolerance, and says which it
picked and why. A 2D entry also says how it was run (its scheme, L/H, and a steady run of
`sim_time` seconds from the lattice column's profile, averaged over the last `window` seconds):
`jaxsph run --fidelity auto` runs it that way unless the user set those options.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources

# model level in the study -> the name `jaxsph run --fidelity` and `jaxsph calibrate --model` use
RUN_NAMES = {"continuum": "column", "lattice": "lattice", "2d-periodic": "sph"}
CALIBRATE_NAMES = {"continuum": "continuum", "lattice": "lattice", "2d-periodic": "sph"}
CALIBRATE_COLUMNS = 10  # particle columns of the channels `calibrate --model sph` builds
COMMANDS = ("run", "calibrate")


class FidelityError(ValueError):
    """No measured level can be chosen; the message says why and what to do."""


@dataclasses.dataclass(frozen=True)
class Choice:
    level: str  # the study's level name (continuum, lattice, 2d-periodic)
    dp: float  # [m]
    error_bound: float  # measured max |U - U_2D,finest| / U_2D,finest + the reference's spread
    cpu_s_per_test: float
    tests: int  # tests the bound was measured on
    reason: str
    # how a 2D entry was measured (None for the columns): scheme, L / H, simulated time and
    # averaging window of the steady run, started from the lattice column's profile
    integrator: str | None = None
    cfl: float | None = None
    length_over_h: float | None = None
    sim_time: float | None = None
    window: float | None = None
    columns: int | None = None  # L = columns x d_p (else L = length_over_h x H)
    sph_scheme: str | None = None  # the 2D scheme, "consistent" or "k17"


def parse_scheme(scheme: str) -> tuple[str, float | None]:
    """(integrator, Courant number) of a study's scheme label: '' is the spec's scheme
    (predictor-corrector at the commands' default C), 'leapfrog C=1' a leapfrog at C = 1."""
    if not scheme:
        return "predictor-corrector", None
    name, _, c = scheme.partition(" C=")
    from jaxsph.state import INTEGRATORS

    if name not in INTEGRATORS or not c:
        raise FidelityError(f"unknown scheme {scheme!r} in the bounds table; expected ''"
                            f" or '<integrator> C=<Courant number>', integrator one of"
                            f" {', '.join(INTEGRATORS)}")
    return name, float(c)


def load(path=None) -> dict:
    """The measured bounds (the shipped table unless `path` is given)."""
    try:
        if path is None:
            text = resources.files("jaxsph").joinpath("data/fidelity.json").read_text()
        else:
            with open(path) as f:
                text = f.read()
    except FileNotFoundError:
        raise FidelityError(
            "no measured error bounds: run `python benchmarks/speed_accuracy.py` and"
            " `--report` to write jaxsph/data/fidelity.json, or choose the model level yourself"
        ) from None
    return json.loads(text)


def _buildable(entry, command: str) -> bool:
    """Whether `command` can build the entry as it was measured. `run` builds every periodic 2D
    configuration (any --length or --columns, --integrator, --cfl, --scheme) and the lattice
    column of its scheme; `calibrate --model lattice` builds the k17 lattice column, `calibrate
    --model sph` the consistent scheme's leapfrog at C = 1 in channels of
    CALIBRATE_COLUMNS particle columns (calibration.ensemble.EnsembleSettings)."""
    if entry["level"] not in RUN_NAMES:
        return False
    if entry["level"] == "lattice" and command == "calibrate":
        # `calibrate --model lattice` builds the study's (k17) lattice column, unmirrored
        return entry.get("sph_scheme") in ("", None, "k17")
    if not entry["level"].startswith("2d"):
        return True
    if entry.get("length_over_h") in ("", None) and not entry.get("columns"):
        return False
    if command == "run":
        return True
    return (entry.get("sph_scheme") == "consistent" and entry.get("scheme") == "leapfrog C=1"
            and int(entry.get("columns") or 0) == CALIBRATE_COLUMNS)


def choose(tolerance: float, *, dp: float | None = None, depth: float | None = None,
           table: dict | None = None, command: str = "run") -> Choice:
    """The cheapest buildable entry whose measured error bound is <= tolerance.

    Args:
      tolerance: the largest acceptable relative error of the depth-mean velocity against the
        finest 2D result (e.g. 0.05).
      dp: only entries at this d_p [m] (the user fixed it), or None for any.
      depth: the shallowest flow depth to be modelled [m]: only entries whose d_p gives it at
        least `scenes.MIN_ROWS` particle rows.
      table: the bounds (default: `load()`).
      command: "run" or "calibrate", which decides what can be built (`_buildable`).
    Raises:
      FidelityError: bad tolerance, or no entry at this d_p.
    """
    if not (tolerance > 0 and math.isfinite(tolerance)):
        raise FidelityError(f"--tolerance {tolerance} must be a positive fraction, e.g. 0.05 for"
                            " 5 %")
    if command not in COMMANDS:
        raise ValueError(f"command {command!r} is not one of {COMMANDS}")
    from jaxsph.scenes import MIN_ROWS

    table = load() if table is None else table
    entries = [e for e in table["levels"] if _buildable(e, command)
               and (dp is None or math.isclose(float(e["dp"]), dp, rel_tol=1e-6))
               and (depth is None or round(depth / float(e["dp"])) >= MIN_ROWS)]
    if not entries:
        where = f" at d_p = {dp} m" if dp is not None else ""
        if depth is not None:
            where += f" with at least {MIN_ROWS} rows over H = {depth} m"
        raise FidelityError(f"no measured model level{where} in the speed-accuracy table;"
                            " drop --dp or choose the model level yourself")
    # the reference is one realisation of a chaotic 2D flow: its measured spread between
    # realisations is added to every bound (a difference smaller than it is not resolved)
    spread = float(table.get("reference_spread", 0.0))

    def bound(e):
        return e["error_bound"] + spread

    def said(e):
        text = f"{100 * bound(e):.2g} %"
        if spread:
            text += (f" = {100 * e['error_bound']:.2g} % measured + {100 * spread:.2g} %"
                     " realisation spread of the 2D reference")
        return text

    meets = [e for e in entries if bound(e) <= tolerance]
    ref = ("the error is against the finest steady 2D run of each test; the measured errors and"
           " their reference: jaxsph/data/fidelity.json")
    if meets:
        best = min(meets, key=lambda e: e["cpu_s_per_test"])
        why = (f"the cheapest of {len(meets)} measured level(s) within the tolerance"
               f" {100 * tolerance:g} %: error bound {said(best)}"
               f" ({best['cpu_s_per_test']:.3g} CPU-s per test, {best['tests']} test(s); {ref})")
    else:
        best = min(entries, key=bound)
        builds = ("columns, periodic 2D" if command == "run" else
                  "columns, 2D with the consistent scheme's leapfrog at C = 1 in"
                  f" {CALIBRATE_COLUMNS} particle columns")
        why = (f"no measured level that this command builds ({builds}) is within the tolerance"
               f" {100 * tolerance:g} %; this is the most accurate of them"
               f" (error bound {said(best)}; {ref})")
    if best["error_bound"] == 0:
        why += (f"; this is the reference itself ({best['tests']} test(s)), whose own"
                " discretisation error is not measured")
    how = {}
    if best["level"].startswith("2d"):
        integrator, cfl = parse_scheme(best.get("scheme") or "")
        lh, cols = best.get("length_over_h"), best.get("columns")
        how = {"integrator": integrator, "cfl": cfl,
               "length_over_h": None if lh in ("", None) else float(lh),
               "columns": int(cols) if cols else None,
               # tables before the consistent scheme were measured with the study's (k17)
               "sph_scheme": best.get("sph_scheme") or "k17",
               "sim_time": best.get("sim_time"), "window": best.get("window")}
    return Choice(level=best["level"], dp=float(best["dp"]), error_bound=bound(best),
                  cpu_s_per_test=best["cpu_s_per_test"], tests=best["tests"], reason=why, **how)


def describe(choice: Choice) -> str:
    name = {"continuum": "continuum column", "lattice": "SPH lattice column",
            "2d-periodic": "2D particle solver (periodic ends)"}[choice.level]
    text = f"fidelity auto: {name} at d_p = {1e3 * choice.dp:g} mm, {choice.reason}"
    if choice.integrator is not None:
        cfl = "the default C" if choice.cfl is None else f"C = {choice.cfl:g}"
        length = (f"L = {choice.columns} d_p" if choice.columns else
                  f"L = {choice.length_over_h:g} H")
        text += (f". Measured with the {choice.sph_scheme} scheme, the {choice.integrator}"
                 f" integrator at {cfl}, {length}")
        if choice.sim_time:
            text += (f", a steady run of {choice.sim_time:g} s from the lattice column's"
                     f" profile averaged over its last {choice.window:g} s")
    return text
