"""The members' scenes, and the channels cut into buckets of similar size (one compiled batch
each).

**Length (Choice).** A uniform flow needs no long channel: `columns` = 10 particle columns
(L = 10 d_p, a little over 3 neighbour cutoffs, the fewest the cell grid allows being 9) instead of
2 H. Measured (`benchmarks/domain_length.py`, results/domain_length.txt; d_p = 4 mm, 30 s from
the column start): S002H60 at 30 (= 2 H), 15 and 10 columns ends at U = 0.21172, 0.21172 and
0.21172 m/s with the members' 0.01 d_p displacement, and at 0.21172 and 0.21126 (-0.22 %) at 30
and 10 columns from a 0.3 d_p disordered start; S004H40 at 20 and 10 columns 0.27587 and 0.27587.
Over the twelve tests at 4 mm it is 2410 particles per member set instead of 8660.

**Buckets.** Channels of different depths have different particle counts, and a batch is
padded to its largest member. The channels are sorted by size and cut into `buckets` groups of
consecutive sizes, the cuts chosen to minimise the padded slots (an exact search over the cut
points). Each bucket is one compiled batch of all its channels' members
(`jaxsph.batch.over_members`: one member after the other on a CPU, vectorised on an
accelerator); the padding waste is reported.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from calibration.ensemble.settings import EnsembleSettings, normal_gravity_of, sound_speed_of
from jaxsph import row_count
from jaxsph.batch import stack
from jaxsph.runner import ChannelSpec, initial_velocity
from jaxsph.scenes import channel


def best_cuts(sizes, count: int) -> list[list[int]]:
    """Indices of `sizes` in at most `count` groups of consecutive sizes (sorted), the cuts
    minimising the padded total sum over groups of (largest size x members)."""
    order = [int(i) for i in np.argsort(np.asarray(sizes), kind="stable")]
    s = [float(sizes[i]) for i in order]
    n, count = len(s), max(1, min(count, len(s)))
    # cost[k][j]: the least padded total of the first j sizes in k groups
    inf = float("inf")
    cost = [[inf] * (n + 1) for _ in range(count + 1)]
    cut = [[0] * (n + 1) for _ in range(count + 1)]
    cost[0][0] = 0.0
    for k in range(1, count + 1):
        for j in range(1, n + 1):
            for i in range(k - 1, j):
                c = cost[k - 1][i] + s[j - 1] * (j - i)
                if c < cost[k][j]:
                    cost[k][j], cut[k][j] = c, i
    k = min(range(1, count + 1), key=lambda k: (cost[k][n], k))
    groups, j = [], n
    while k > 0:
        i = cut[k][j]
        groups.append(order[i:j])
        j, k = i, k - 1
    return groups[::-1]


def padding_waste(sizes, groups) -> float:
    """Empty slots over all slots when each group is padded to its largest member."""
    slots = sum(max(sizes[i] for i in g) * len(g) for g in groups)
    return 1.0 - sum(sizes) / slots



def member_scene(spec: ChannelSpec, k: int, settings: EnsembleSettings, lmax, hmax, velocity,
                  sphere_diameter, sound_speed, dtype=None):
    s = settings
    return channel(depth=spec.depth, slope=spec.slope, rd=spec.rd, dp=s.dp,
                   length=s.length(spec.depth), sphere_diameter=sphere_diameter,
                   velocity=velocity, length_max=lmax, depth_max=hmax, jitter=s.noise,
                   datum=spec.reference,
                   seed=s.seed + 7919 * k + 1, scheme=s.scheme, dtype=dtype or s.jnp_dtype,
                   turbulence=s.turbulence, integrator=s.integrator, cfl=s.cfl,
                   sound_speed=sound_speed, normal_gravity=normal_gravity_of(sound_speed, s),
                   **s.near_bed())


def channel_particles(spec: ChannelSpec, settings: EnsembleSettings) -> int:
    """Particles of one member (fluid and bed), for the bucketing."""
    from jaxsph.scenes import BED_ROWS

    nx = int(round(settings.length(spec.depth) / settings.dp))
    return nx * (row_count(spec.model_depth, settings.dp) + BED_ROWS)


def bucket_sound_speed(group, specs, s: EnsembleSettings, sphere_diameter: float = 0.024
                       ) -> float:
    """c_0 of one bucket: the settings' own, or the largest `sound_speed_of` the channels'
    column starts (one compiled batch has one c_0)."""
    if s.sound_speed is not None:
        return float(s.sound_speed)
    u_max = 0.0
    for i in group:
        z = np.linspace(0.0, specs[i].model_depth, 201)
        u_max = max(u_max, float(np.max(np.abs(column_start(specs[i], s, sphere_diameter)(z)))))
    return sound_speed_of(u_max)


def bucket_directions(group, specs, s: EnsembleSettings, sound_speed: float,
                      sphere_diameter: float = 0.024):
    """d(scene)/dR_d of every member of the channels specs[group] (`jaxsph.tangents`), stacked
    like `bucket_batch`'s scenes: the builder's central differences at R_d (1 +- step), each
    with its own column start (solved before, in the run's dtype)."""
    from jaxsph import tangents

    lmax = max(s.length(specs[i].depth) for i in group)
    hmax = max(specs[i].model_depth for i in group)
    dirs = []
    for i in group:
        sp = specs[i]
        h = tangents.DIRECTION_STEP * max(abs(float(sp.rd)), 1e-12)
        starts = {r: column_start(dataclasses.replace(sp, rd=r), s, sphere_diameter)
                  for r in (float(sp.rd) + h, float(sp.rd) - h, float(sp.rd))}
        for k in range(s.members):
            def build(rd, dtype, k=k, sp=sp, starts=starts):
                return member_scene(dataclasses.replace(sp, rd=rd), k, s, lmax, hmax,
                                     starts[rd], sphere_diameter, sound_speed, dtype=dtype)

            dirs.append(tangents.directions(build, {"rd": float(sp.rd)}, dtype=s.jnp_dtype))
    return tangents.stack_directions(dirs)


def bucket_batch(group, specs, s: EnsembleSettings, sphere_diameter: float = 0.024):
    """The batch of every member of the channels specs[group] (one bucket)."""
    lmax = max(s.length(specs[i].depth) for i in group)
    hmax = max(specs[i].model_depth for i in group)
    c0 = bucket_sound_speed(group, specs, s, sphere_diameter)
    scenes = []
    for i in group:
        vel = column_start(specs[i], s, sphere_diameter)
        scenes += [member_scene(specs[i], k, s, lmax, hmax, vel, sphere_diameter, c0)
                   for k in range(s.members)]
    return stack(scenes)


@functools.lru_cache(maxsize=64)
def _column_start_cached(spec: ChannelSpec, dp, sphere_diameter, turbulence, scheme, near_bed):
    return initial_velocity(spec, "column", dp=dp, sphere_diameter=sphere_diameter,
                            turbulence=turbulence, scheme=scheme, near_bed=dict(near_bed))


def column_start(spec, s, sphere_diameter):
    """The members' start: the lattice column of the runs' own scheme and near-bed options (the
    2D scheme's exact 1D reduction) at the channel's R_d."""
    key = ChannelSpec(depth=float(spec.depth), slope=float(spec.slope), rd=float(spec.rd),
                      datum=spec.datum, datum_offset=float(spec.datum_offset))
    return _column_start_cached(key, s.dp, float(sphere_diameter), s.turbulence, s.scheme,
                                tuple(sorted(s.near_bed().items())))
