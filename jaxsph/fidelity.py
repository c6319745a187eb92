"""`--fidelity auto`: the cheapest model level and resolution whose measured error is small enough.

The errors are measured, not assumed: `benchmarks/speed_accuracy.py --report` writes
`jaxsph/data/fidelity.json`, one entry per model level and d_p (and, for the 2D solver, how it
was run) with its CPU cost per test and two errors against the converged model of each test (at
the shipped R_d: the continuum column's U, and the resolution ladder's d_p -> 0 limit of R_d):
`error_bound`, the largest relative error of U at a fixed R_d, which `jaxsph run` is held to,
and `rd_error_bound`, the largest relative error of the level's own calibrated R_d, which
`jaxsph calibrate` is held to. `choose` picks, among the entries a command can build, the
cheapest whose error is within the user's tolerance, and says which it picked and why. The table
records the code's defaults it was measured with (`code_defaults`); tests/test_fidelity.py fails
when the shipped defaults differ from them, so that the table cannot go stale silently.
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
    sound_speed: float | str | None = None  # c_0 [m/s] of a 2D entry, or "rule" (the calibration's)


def code_defaults() -> dict:
    """The code's defaults that the study's numbers depend on, as the table records them.

    The 2D level is the calibration's (`calibration.ensemble.DEFAULT_SETTINGS`): its scheme and
    resolved near-bed discretisation, the sound-speed rule, the run length and averaging; the
    datum and loss of `jaxsph calibrate` on the flume tests; the resolution ladder's d_p. A
    shipped table whose `defaults` differ from these was measured on other physics
    (tests/test_fidelity.py fails).
    """
    from calibration import ensemble
    from calibration.data import reconstructions
    from calibration.losses import default_loss
    from calibration.resolution import LADDER
    from jaxsph.datum import DEFAULT_DATUM

    s = ensemble.DEFAULT_SETTINGS
    cfg = s.config()
    return {
        "scheme": s.scheme, "turbulence": s.turbulence,
        "near_bed": {"wall": cfg.wall, "sps": cfg.sps, "drag_points": int(cfg.drag_points)},
        "datum": DEFAULT_DATUM, "loss": default_loss(reconstructions()),
        "sound_speed": ("rule" if s.sound_speed is None else float(s.sound_speed)),
        "sound_speed_rule": {"floor": float(ensemble.SOUND_SPEED_FLOOR),
                             "mach_factor": float(ensemble.MACH_FACTOR),
                             "compression_sound_speed": s.compression_sound_speed},
        "integrator": s.integrator, "cfl": float(s.cfl), "columns": s.columns,
        "duration": float(s.duration), "window": float(s.window), "asymptote": bool(s.asymptote),
        "members": int(s.members), "noise": float(s.noise), "dtype": s.dtype,
        "ladder_dps": [float(d) for d in LADDER],
    }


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
    configuration at a fixed c_0 (any --length or --columns, --integrator, --cfl, --scheme) and
    every column; `calibrate` builds the columns (its lattice column is the consistent scheme's)
    and, with --model sph, the calibration's 2D runs (calibration.ensemble.DEFAULT_SETTINGS: the
    consistent scheme's leapfrog at C = 1 in CALIBRATE_COLUMNS particle columns, c_0 by its
    rule, corrected to the fitted asymptote)."""
    if entry["level"] not in RUN_NAMES:
        return False
    if entry["level"] == "lattice" and command == "calibrate":
        return entry.get("sph_scheme") in ("", None, "consistent")
    if not entry["level"].startswith("2d"):
        return True
    if entry.get("length_over_h") in ("", None) and not entry.get("columns"):
        return False
    # the calibration's runs (c_0 by its rule with the bed-normal gravity scaled, corrected to a
    # fitted asymptote) are built by `calibrate` only; runs at a fixed c_0 by `run` only
    by_rule = entry.get("sound_speed") == "rule" or bool(entry.get("asymptote"))
    if command == "run":
        return not by_rule
    if "sound_speed" in entry and not by_rule:
        return False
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

    # `run` is held to U at a fixed R_d, `calibrate` to the R_d it finds (where measured)
    key = "error_bound"
    if command == "calibrate" and any("rd_error_bound" in e for e in entries):
        key = "rd_error_bound"
        entries = [e for e in entries if key in e]
    what = {"error_bound": "U at a fixed R_d", "rd_error_bound": "the calibrated R_d"}[key]

    def bound(e):
        return e[key] + spread

    def said(e):
        text = f"{100 * bound(e):.2g} % in {what}"
        if spread:
            text += (f" = {100 * e['error_bound']:.2g} % measured + {100 * spread:.2g} %"
                     " realisation spread of the 2D reference")
        return text

    meets = [e for e in entries if bound(e) <= tolerance]
    against = table.get("reference", "the finest steady 2D run of each test")
    ref = f"the error is against {against}; the measured errors: jaxsph/data/fidelity.json"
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
    if best[key] == 0:
        why += (f"; this is the reference itself ({table['reference_check']})"
                if "reference_check" in table else
                f"; this is the reference itself ({best['tests']} test(s)), whose own"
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
    how["sound_speed"] = best.get("sound_speed")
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
        if choice.sound_speed == "rule":
            text += ", c_0 by the calibration's rule, corrected to the fitted asymptote"
        elif choice.sound_speed is not None:
            text += f", c_0 = {float(choice.sound_speed):g} m/s"
    return text
