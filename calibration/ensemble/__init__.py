"""Ensembles of long 2D runs: the particle solver's steady flow at given R_d, with its spread.

    settings = EnsembleSettings(dp=0.004, duration=8.0, window=4.0, members=3)
    stage = run_ensemble(specs, settings, workdir="out/stage_1")   # specs: ChannelSpec list
    stage.u_at(i, z)          # member-mean velocity of channel i at elevations z [m/s]
    stage.bulk                # [channels, members] time-averaged U of each member [m/s]

Every (channel, member) is one periodic channel, `columns` particle columns long (or
`length_over_h` H), started from the SPH lattice column's steady profile at its R_d
(`init="column"`). The members of a channel differ only by a tiny random displacement of the
fluid particles (`noise` d_p along each axis, seeded by the member's index), so the spread of
their results measures how much of an answer depends on the particle arrangement rather than
on R_d.

A stage goes down these layers, one module each:

    settings   EnsembleSettings: d_p, run length, members, scheme; the sound speed rule
    buckets    each member's scene; the channels cut into buckets of similar size
    run        run_ensemble: each bucket run (or resumed from its checkpoint) to its end
    observe    RowObserver: the rows' time averages; the profile and U above the datum
    asymptote  each member's U(t) corrected to its fitted asymptote; its drift
    result     EnsembleResult: what the stage hands to the calibration
"""

from calibration.ensemble.asymptote import STEADY_TOL, asymptote
from calibration.ensemble.buckets import (
    best_cuts,
    bucket_batch,
    bucket_directions,
    bucket_sound_speed,
    channel_particles,
    padding_waste,
)
from calibration.ensemble.observe import (
    RowObserver,
    member_bulk,
    member_bulk_tangent,
    row_profile,
    rows_at,
)
from calibration.ensemble.result import EnsembleResult
from calibration.ensemble.run import START_SIZES, run_ensemble
from calibration.ensemble.settings import (
    COMPRESSION_SOUND_SPEED,
    DEFAULT_SETTINGS,
    MACH_FACTOR,
    SOUND_SPEED_FLOOR,
    EnsembleSettings,
    normal_gravity_of,
    sound_speed_of,
)

__all__ = [
    "COMPRESSION_SOUND_SPEED", "DEFAULT_SETTINGS", "MACH_FACTOR", "SOUND_SPEED_FLOOR",
    "START_SIZES", "STEADY_TOL", "EnsembleResult", "EnsembleSettings", "RowObserver",
    "asymptote", "best_cuts", "bucket_batch", "bucket_directions", "bucket_sound_speed",
    "channel_particles", "member_bulk", "member_bulk_tangent", "normal_gravity_of",
    "padding_waste", "row_profile", "rows_at", "run_ensemble", "sound_speed_of",
]
