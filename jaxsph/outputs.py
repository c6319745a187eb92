"""What each dataset of jaxsph's HDF5 files holds: its units and meaning, written beside it.

Every dataset that `jaxsph.io` writes carries two string attributes, `units` (SI, "1" for a
dimensionless number, "none" for flags, kinds and booleans) and `meaning` (what it is, at which
instant or over which time it is averaged, and over which particles or depth). They are looked
up by the dataset's path in the file:

    units, meaning = describe("series/U_over_H_above_datum", RUN_FILE)

Arrays of a batch of channels have the channel axis first (state, profiles, checkpoint), or
second after the chunk axis (series: [chunks, channels]).
"""

from __future__ import annotations

NOT_DESCRIBED = "not described by the program that wrote it"

_FINAL = "at the end of the run"
_ROWS = ("per z bin (one per particle row by default, centred on `profiles/z`), over the"
         " channel's whole length, of the active fluid particles in the bin")
_WINDOW = ("time average over the averaging window (the last `duration - average_from` s of the"
           " run, each step weighted by its dt)")
_SUM = ("running dt-weighted sum, over the steps of the averaging window taken so far, of the"
        " active fluid particles' {what} in each z bin (ProfileObserver; the profile is the"
        " sum over `count`)")


def _particles(prefix: str, when: str) -> dict:
    return {
        f"{prefix}/pos": ("m", f"particle positions (x downstream, z bed-normal above the"
                               f" zero-velocity plane, the model's own z) {when}; [N, 2] per"
                               " channel, padded slots inactive"),
        f"{prefix}/vel": ("m/s", f"particle velocities (u downstream, w bed-normal) {when};"
                                 " [N, 2] per channel"),
        f"{prefix}/rho": ("kg/m^3", f"particle densities {when}; [N] per channel"),
    }


def _tags(prefix: str, when: str) -> dict:
    return {
        f"{prefix}/kind": ("none", f"particle kind {when}: 0 fluid, 1 bed, 2 inflow buffer,"
                                   " 3 outflow buffer (jaxsph.state)"),
        f"{prefix}/active": ("none", f"whether each particle slot holds a particle {when}"
                                     " (False: padding)"),
    }


# the loop carry (jaxsph.integrate.Carry) of any checkpoint; its accumulator is the caller's
CARRY = {
    **_particles("checkpoint/state", "at the checkpoint"),
    **_tags("checkpoint/tags", "at the checkpoint"),
    "checkpoint/placed": ("none", "slots placed anew since the last neighbour-list rebuild"),
    "checkpoint/t_left": ("s", "simulated time left until the run's end, at the chunk's start"
                               " (0 in a finished run's file)"),
    "checkpoint/elapsed": ("s", "simulated time since the chunk's start"),
    "checkpoint/flags": ("none", "status bits per channel (jaxsph.status; 0: ok)"),
    "checkpoint/steps": ("1", "steps taken with dt > 0 in the chunk"),
    "checkpoint/fail_elapsed": ("s", "elapsed time when the channel became unstable (-1: it"
                                     " did not)"),
    "checkpoint/max_count": ("1", "largest neighbour count seen (sizes a regrown list)"),
    "checkpoint/max_cell": ("1", "fullest neighbour-grid cell seen (sizes a regrown grid)"),
}

# `diagnostics.ProfileObserver`'s accumulator, as a checkpoint holds it
PROFILE_ACCUM = {
    "checkpoint/accum/window": ("s", "length of the averaging window: steps with at most this"
                                     " much simulated time left are counted"),
    "checkpoint/accum/weight": ("s", "simulated time accumulated so far in the averaging"
                                     " window"),
    "checkpoint/accum/count": ("s", _SUM.format(what="count (particle-seconds)")),
    "checkpoint/accum/u": ("m", _SUM.format(what="streamwise velocity u")),
    "checkpoint/accum/w": ("m", _SUM.format(what="bed-normal velocity w")),
    "checkpoint/accum/uw": ("m^2/s", _SUM.format(what="product u w")),
    "checkpoint/accum/dudz": ("1", _SUM.format(what="SPH du/dz")),
    "checkpoint/accum/tau_xz": ("m^2/s", _SUM.format(what="SPS shear stress tau_xz / rho")),
    "checkpoint/accum/drag": ("m/s", _SUM.format(what="roughness drag acceleration")),
    "checkpoint/accum/nu_t": ("m^2", _SUM.format(what="eddy viscosity nu_t")),
    "checkpoint/accum/station_u": ("m", "running dt-weighted sum of u of the fluid particles"
                                        " within L/8 of the stations x = 0.25, 0.5, 0.75 L"
                                        " (all depths)"),
    "checkpoint/accum/station_n": ("s", "running dt-weighted count of the fluid particles"
                                        " within L/8 of each station"),
}

# `jaxsph.runner.run_channels`'s time series: one row per chunk of steps
RUN_SERIES = {
    "series/time": ("s", "simulated time at the end of each chunk (per channel in a batch)"),
    "series/depth_mean_u": (
        "m/s", "instantaneous mean streamwise velocity of all active fluid particles at the end"
               " of each chunk: the mean over the whole model depth D (from the zero-velocity"
               " plane, including the roughness layer below the datum) and the channel's"
               " length. Not the U compared with the measured U in the crest datum (see"
               " U_over_H_above_datum); the steady-state test reads it"),
    "series/U_over_H_above_datum": (
        "m/s", "instantaneous mean streamwise velocity over the stated depth H above the datum,"
               " at the end of each chunk: the active fluid particles weighted by the part of"
               " their row slab (z +- dz/2) above the datum plane z = R_d - offset (crest"
               " datum; z = 0 in the bed datum), over the channel's length"
               " (diagnostics.velocity_above); equal to (1/H) int over (datum, D] of u dz for"
               " particles on their rows. The instantaneous counterpart of the summary's"
               " U_model (which takes the profile averaged over the averaging window), and the"
               " series to compare with the measured U. NaN for chunks run before it was"
               " recorded (a file resumed from an older run)"),
    "series/max_density_dev": ("1", "instantaneous max |rho / 1000 - 1| over every particle"
                                    " slot (fluid and bed) at the end of each chunk"),
}

# `diagnostics.profiles` of a run (time-averaged over the averaging window)
PROFILES = {
    "profiles/z": ("m", "z bin centres, above the zero-velocity plane (the model's own z;"
                        " the datum lies at R_d - offset in the crest datum, see the file's"
                        " `datum` attribute)"),
    "profiles/u": ("m/s", f"streamwise velocity: {_WINDOW}, {_ROWS}; NaN in an empty bin"),
    "profiles/dudz": ("1/s", f"SPH velocity gradient du/dz: {_WINDOW}, {_ROWS}"),
    "profiles/tau_xz": ("m^2/s^2", f"SPS shear stress tau_xz / rho: {_WINDOW}, {_ROWS}"),
    "profiles/drag": ("m/s^2", f"roughness drag acceleration (streamwise): {_WINDOW}, {_ROWS}"),
    "profiles/nu_t": ("m^2/s", f"eddy viscosity: {_WINDOW}, {_ROWS}"),
    "profiles/reynolds_xz": ("m^2/s^2", "resolved Reynolds stress -<u'w'> = -(<uw> - <u><w>) of"
                                        f" the particles' own fluctuations: {_WINDOW}, {_ROWS}"),
    "profiles/count": ("1", f"number of fluid particles in each z bin: {_WINDOW}"),
    "profiles/weight": ("s", "the simulated time the profiles average over"),
    "profiles/station_u": ("m/s", f"mean streamwise velocity over all depths of the fluid"
                                  " particles within L/8 of x = 0.25, 0.5, 0.75 L: "
                                  f"{_WINDOW} (the uniformity check)"),
}

# everything a `jaxsph run` file holds (`io.write_checkpoint` and `io.write_results`)
RUN_FILE = {**CARRY, **PROFILE_ACCUM, **RUN_SERIES, **PROFILES,
            **_particles("state", _FINAL), **_tags("state", _FINAL)}

# a column-model run's file (`jaxsph run --fidelity column|lattice`), its steady profiles
COLUMN_FILE = {
    "profiles/z": ("m", "the column's elevations (cell centres or lattice rows) above the"
                        " zero-velocity plane (the model's own z); [channels, M]"),
    "profiles/u": ("m/s", "steady streamwise velocity at each elevation (no time average: the"
                          " column's steady solution); padded rows repeat the top row"),
    "profiles/mask": ("none", "the real entries (False: padding above the channel's depth)"),
    "profiles/dudz": ("1/s", "steady du/dz at each elevation (the model's own gradient)"),
    "profiles/tau": ("m^2/s^2", "steady turbulent shear stress tau_xz / rho = nu_t du/dz at"
                                " each elevation"),
}


def describe(path: str, described: dict | None = None) -> tuple[str, str]:
    """(units, meaning) of the dataset at `path` in a file: from `described`, then the loop
    carry's; a forward-mode tangent (`tangent/...`) is the derivative of its checkpoint entry."""
    table = {**CARRY, **(described or {})}
    if path in table:
        return table[path]
    if path.startswith("tangent/"):
        of = "checkpoint/" + path[len("tangent/"):]
        units, meaning = table.get(of, ("?", NOT_DESCRIBED))
        return (f"({units}) per unit of theta",
                f"forward-mode tangent d({of})/d(theta), one row per direction theta (R_d [m]"
                f" in a calibration; jaxsph.tangents), of: {meaning}")
    return "?", NOT_DESCRIBED
