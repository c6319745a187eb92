"""Reference velocity profiles: users' measured files, and the twelve flume tests' reconstructions.

Two kinds of reference exist (spec section 8), and every object, file, legend and table says which:

- a **measured** profile from a file: CSV with the header `z,u` or HDF5 with datasets `z` and `u`,
  z in metres above the profile's datum, u in m/s;
- a **log-law RECONSTRUCTION** from the measured bulk velocity U of a flume test (the test's PIV
  profile is not public): u = u* ((1/kappa) ln(z / k_s) + B_r) (Eq. 21), kappa = 0.41, B_r = 8.5,
  clipped at u >= 0, with k_s chosen so that its depth mean over (0, H] is U
  (`jaxsph.diagnostics.log_law_reconstruction`).

Every profile carries its **datum** (`jaxsph.datum.Datum`): the plane that its depth H and its z
are measured from, the sphere crests by default (or a plane `offset` below them), or the
zero-velocity plane ("bed"). A reconstruction lives in its datum's frame (z from the datum, the
log law's origin on it, u* = sqrt(g H S0) the shear velocity at the datum); the model is compared
with a profile at z + R_d - offset above its zero-velocity plane in the crest reading.

    ref = reconstruction("S004H40")                  # 20 elevations, labelled a reconstruction
    ref = load_profile("piv.csv", depth=0.05, slope=0.004, datum=Datum("crest", 0.006))
"""

from __future__ import annotations

import csv
import dataclasses
import os

import numpy as np

from jaxsph.cases import SPHERE_DIAMETER, flume_cases, get_case
from jaxsph.datum import BED_DATUM, CREST_DATUM, Datum
from jaxsph.diagnostics import log_law, log_law_reconstruction

RECONSTRUCTION = "log-law reconstruction from U"  # the `reference` entry of such profiles
RECONSTRUCTION_LABEL = "RECONSTRUCTION (log law from measured U)"  # legends and tables
MIN_POINTS = 3
N_RECONSTRUCTION = 20
GRAVITY = 9.81


class ProfileError(ValueError):
    """A profile that cannot be used; the message says what is wrong and how to fix it."""


@dataclasses.dataclass(frozen=True, eq=False)
class Profile:
    """A reference velocity profile and the channel it belongs to (host numpy).

    Attributes:
      z: elevations above the datum [M] [m], strictly increasing, 0 < z <= H.
      u: streamwise velocities [M] [m/s].
      depth: flow depth H above the datum [m].
      slope: bed slope S0 [-].
      sphere_diameter: d_s [m]; R_d is calibrated in (0, d_s].
      bulk_velocity: U [m/s]: the measured bulk velocity of a flume test (its discharge over
        H), else the depth mean of the profile's points (see `depth_mean`).
      test_id: flume test id, or a name derived from the file.
      role: "C" or "V" for a flume test (its role in the study), "-" otherwise.
      reference: where the profile comes from: RECONSTRUCTION or the file name.
      reconstructed: True for a log-law reconstruction (never a measurement).
      ks: k_s of a reconstruction [m] (None for a measurement).
      datum: where H and z are measured from (`jaxsph.datum.Datum`; default: the crests).
      measured_bulk: bulk_velocity was measured (a flume test's discharge over H), and the
        model's mean over H above the datum is compared with it (`jaxsph.datum`); False: it is
        the profile's own depth mean, and the same quadrature of the model at z is compared.
    """

    z: np.ndarray
    u: np.ndarray
    depth: float
    slope: float
    sphere_diameter: float = SPHERE_DIAMETER
    bulk_velocity: float | None = None
    test_id: str = "profile"
    role: str = "-"
    reference: str = ""
    reconstructed: bool = False
    ks: float | None = None
    datum: Datum = CREST_DATUM
    measured_bulk: bool = False

    @property
    def u_star(self) -> float:
        """Shear velocity sqrt(g H S0) [m/s]."""
        return float(np.sqrt(GRAVITY * self.depth * self.slope))

    @property
    def label(self) -> str:
        """Legend text; a reconstruction always says so."""
        if self.reconstructed:
            return f"{self.test_id} {RECONSTRUCTION_LABEL}"
        return f"{self.test_id} measured ({os.path.basename(self.reference)})"

    @property
    def kind(self) -> str:
        return "RECONSTRUCTION" if self.reconstructed else "measured"


def depth_mean(z, u, depth, datum: Datum = BED_DATUM) -> float:
    """Depth mean of a sampled profile over (0, H] above its datum [m/s]: trapezoids, constant
    above the top point (the usual extrapolation when the top of the flow was not measured); at
    the datum u = 0 on the zero-velocity plane (datum bed), the lowest point's u held down to a
    datum on or below the crests (crest), where the flow does not stop. The flow below the datum
    is not measured and not counted. `calibration.losses.depth_mean` is its traced twin."""
    z = np.concatenate([[0.0], np.asarray(z, float), [depth]])
    u = np.asarray(u, float)
    u = np.concatenate([[u[0] if datum.crest else 0.0], u, [u[-1]]])
    return float(np.trapezoid(u, z) / depth)


def check_profile(z, u, *, depth, source="the profile", rows=None, row_word="row",
                  datum: Datum = CREST_DATUM, sphere_diameter: float = SPHERE_DIAMETER):
    """Checks a profile; raises ProfileError naming the problem and its fix.

    Args:
      z, u: elevations above the datum [m] and velocities [m/s], [M] each.
      depth: flow depth H above the datum [m].
      source: what to call the data in messages (a file name).
      rows: the file's line (or entry) numbers of the points, for messages (default 1..M).
      row_word: what to call them ("line" for a CSV file, "entry" for HDF5 datasets).
      datum: the profile's datum; sphere_diameter: d_s [m] (an offset must lie within it).
    """
    z = np.asarray(z, float)
    u = np.asarray(u, float)
    rows = np.arange(1, z.size + 1) if rows is None else np.asarray(rows)
    if not (np.isfinite(depth) and depth > 0):
        raise ProfileError(f"the flow depth H = {depth} m must be positive; pass --depth H in m")
    try:
        datum.check(sphere_diameter)
    except ValueError as e:
        raise ProfileError(f"{e} (--datum-offset)") from None
    if datum.offset >= depth:
        raise ProfileError(f"the datum lies {datum.offset:g} m below the crests, as deep as the"
                           f" flow depth H = {depth:g} m above it; check --datum-offset and"
                           " --depth")
    if z.shape != u.shape or z.ndim != 1:
        raise ProfileError(f"{source}: z and u must be 1D and of equal length, got shapes"
                           f" {z.shape} and {u.shape}")
    if z.size < MIN_POINTS:
        raise ProfileError(f"{source} has {z.size} point(s); at least {MIN_POINTS} are needed"
                           " to compare profiles and their gradients. Add measurement elevations.")
    at = lambda i: f"{row_word} {rows[i]}"  # noqa: E731
    for name, v in (("z", z), ("u", u)):
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ProfileError(f"{source}: {name} is not a finite number at {at(bad[0])}"
                               f" ({name} = {v[bad[0]]}); remove that point or fill in its"
                               f" value ({bad.size} such point(s) in all)")
    bad = np.flatnonzero(np.diff(z) <= 0)
    if bad.size:
        i = bad[0]
        raise ProfileError(f"{source}: z must increase strictly, but {at(i + 1)} has z ="
                           f" {z[i + 1]:.6g} m after z = {z[i]:.6g} m at {at(i)}; sort the"
                           " points by z and merge repeated elevations")
    if z[0] <= 0:
        if not datum.crest:
            raise ProfileError(f"{source}: z = {z[0]:.6g} m at {at(0)} is not above the"
                               " zero-velocity plane z = 0 (--datum bed: z is measured from that"
                               " plane); remove the points at or below it, or, if z was measured"
                               " from the sphere crests, use --datum crest (the default)")
        raise ProfileError(f"{source}: z = {z[0]:.6g} m at {at(0)} is not above the datum"
                           f" ({datum.plane}); z must be measured upwards from it."
                           " If the datum lies lower, give its depth below the crests with"
                           " --datum-offset (e.g. --datum-offset 0.006); a point below the"
                           " zero-velocity plane cannot be fitted")
    if z[-1] > depth * (1 + 1e-9):
        i = int(np.flatnonzero(z > depth * (1 + 1e-9))[0])
        raise ProfileError(f"{source}: z = {z[i]:.6g} m at {at(i)} lies above the water"
                           f" surface at H = {depth:.6g} m; check --depth (it is measured from"
                           f" the datum: {datum.describe()}), --datum, or the units (z in"
                           " metres)")


def _read_csv(path):
    """(z, u, rows) of a CSV file with a `z,u` header; '#' lines are comments."""
    try:
        with open(path, newline="") as f:
            lines = [(i + 1, line) for i, line in enumerate(f)]
    except UnicodeDecodeError:
        raise ProfileError(f"{path} is not a text CSV file; give a CSV with header z,u or an HDF5"
                           " file (.h5) with datasets z and u") from None
    body = [(i, line) for i, line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not body:
        raise ProfileError(f"{path} is empty; it needs a header line 'z,u' and at least"
                           f" {MIN_POINTS} rows of numbers")
    reader = csv.reader([line for _, line in body])
    header = [h.strip().lower() for h in next(reader)]
    missing = [c for c in ("z", "u") if c not in header]
    if missing:
        raise ProfileError(f"{path}: missing column(s) {', '.join(repr(m) for m in missing)}; the"
                           f" first line must be the header 'z,u' (found {','.join(header)!r})."
                           " z: metres above the datum (--datum), u: m/s")
    iz, iu = header.index("z"), header.index("u")
    z, u, rows = [], [], []
    for (lineno, _), rec in zip(body[1:], reader, strict=True):
        if len(rec) <= max(iz, iu):
            raise ProfileError(f"{path}: line {lineno} has {len(rec)} field(s), fewer than the"
                               " header's; every row needs a z and a u")
        vals = []
        for name, k in (("z", iz), ("u", iu)):
            text = rec[k].strip()
            try:
                vals.append(float(text) if text else float("nan"))
            except ValueError:
                raise ProfileError(f"{path}: line {lineno}: {name} = {text!r} is not a number;"
                                   " use plain decimals (e.g. 0.012) with '.' as the decimal"
                                   " point") from None
        z.append(vals[0])
        u.append(vals[1])
        rows.append(lineno)
    return np.asarray(z, float), np.asarray(u, float), np.asarray(rows)


def _read_hdf5(path):
    import h5py

    with h5py.File(path, "r") as f:
        names = sorted(f.keys())
        missing = [k for k in ("z", "u") if k not in f or not isinstance(f[k], h5py.Dataset)]
        if missing:
            raise ProfileError(f"{path}: missing HDF5 dataset(s) {', '.join(missing)} at the file's"
                               f" top level (found {names or 'nothing'}); store the elevations"
                               " [m above the datum] as 'z' and the velocities"
                               " [m/s] as 'u', both 1D")
        z = np.asarray(f["z"][()], float)
        u = np.asarray(f["u"][()], float)
    if z.ndim != 1 or u.ndim != 1 or z.shape != u.shape:
        raise ProfileError(f"{path}: datasets z and u must be 1D and of equal length, got shapes"
                           f" {z.shape} and {u.shape}")
    return z, u, np.arange(1, z.size + 1)


def _is_hdf5(path) -> bool:
    import h5py

    return h5py.is_hdf5(path)


def load_profile(
    path,
    *,
    depth: float,
    slope: float,
    sphere_diameter: float = SPHERE_DIAMETER,
    datum: Datum | str | None = None,
    test_id: str | None = None,
) -> Profile:
    """Reads and checks a measured profile (CSV `z,u` or HDF5 datasets `z`, `u`).

    Args:
      path: the file; HDF5 is recognised by its signature, anything else is read as CSV.
      depth, slope: H [m] (from the datum) and S0 [-] of the flow.
      sphere_diameter: d_s [m].
      datum: where H and the file's z are measured from (`jaxsph.datum.Datum`, or "crest" /
        "bed"; None: the crests).
      test_id: a name for tables (default: the file's stem).

    Raises:
      ProfileError (a ValueError) saying what is wrong with the file and how to fix it.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ProfileError(f"profile {path!r} is a folder; give the path of a CSV (z,u) or HDF5"
                           " (datasets z, u) file inside it")
    if not os.path.isfile(path):
        raise ProfileError(f"profile file {path!r} does not exist; give the path of a CSV (z,u)"
                           " or HDF5 (datasets z, u) file")
    if slope is None or not (np.isfinite(slope) and 0 <= slope < 1):
        raise ProfileError(f"the bed slope S0 = {slope} must lie in [0, 1); pass --slope S0")
    if depth is None:
        raise ProfileError("a measured profile needs its flow depth; pass --depth H in m")
    try:
        hdf5 = _is_hdf5(path)
        z, u, rows = _read_hdf5(path) if hdf5 else _read_csv(path)
    except ProfileError:
        raise
    except OSError as e:  # unreadable, or an HDF5 file cut short
        raise ProfileError(f"profile file {path!r} cannot be read ({e}); check that it is"
                           " complete and readable, or export it again") from None
    datum = Datum.of(datum)
    check_profile(z, u, depth=depth, source=path, rows=rows,
                  row_word="entry" if hdf5 else "line", datum=datum,
                  sphere_diameter=sphere_diameter)
    name = test_id or os.path.splitext(os.path.basename(path))[0]
    return Profile(z=z, u=u, depth=float(depth), slope=float(slope),
                   sphere_diameter=float(sphere_diameter),
                   bulk_velocity=depth_mean(z, u, depth, datum), test_id=name, role="-",
                   reference=os.path.basename(path), reconstructed=False, datum=datum)


def reconstruction_elevations(depth, n: int = N_RECONSTRUCTION) -> np.ndarray:
    """n elevations at the midpoints of n equal slices of (0, H] [m] (their mean is the midpoint
    rule of the depth mean, so the samples carry the bulk velocity they were built from)."""
    return (np.arange(n) + 0.5) * depth / n


def reconstruction(test_id: str, *, n: int = N_RECONSTRUCTION,
                   sphere_diameter: float = SPHERE_DIAMETER, datum: Datum | None = None
                   ) -> Profile:
    """The log-law RECONSTRUCTION of a flume test's profile from its measured bulk velocity.

    u(z) = max(u* ((1/kappa) ln(z / k_s) + B_r), 0) (Eq. 21), u* from the table, k_s such that the
    depth mean over (0, H] is the measured U. Not a measurement: labelled so everywhere. It is
    referred to `datum` (None: the crests): z and the log law's origin on the datum, H the table's
    depth above it; its numbers are the same in every datum, its place in the model is not.
    """
    datum = Datum.of(datum)
    try:
        datum.check(sphere_diameter)
    except ValueError as e:
        raise ProfileError(f"{e} (--datum-offset)") from None
    case = get_case(test_id)
    u_star = case.u_star
    ks = log_law_reconstruction(depth=case.depth, u_star=u_star,
                                bulk_velocity=case.bulk_velocity)
    z = reconstruction_elevations(case.depth, n)
    u = np.maximum(log_law(z, u_star, ks), 0.0)
    return Profile(z=z, u=u, depth=case.depth, slope=case.slope, sphere_diameter=sphere_diameter,
                   bulk_velocity=case.bulk_velocity, test_id=case.test_id, role=case.role,
                   reference=RECONSTRUCTION, reconstructed=True, ks=ks, datum=datum,
                   measured_bulk=True)


def new_flow(depth: float, slope: float, *, sphere_diameter: float = SPHERE_DIAMETER,
             datum: Datum | str | None = None, n: int = N_RECONSTRUCTION) -> Profile:
    """A flow that was not measured (for a law's prediction, `calibration.predict`): its channel
    and the reconstruction's elevations, with no velocities (u = 0, U unknown: nan)."""
    datum = Datum.of(datum)
    if not (np.isfinite(depth) and depth > 0 and np.isfinite(slope) and slope > 0):
        raise ProfileError(f"depth H = {depth} m and slope S0 = {slope} must be positive (e.g."
                           " --depth 0.065 --slope 0.0035)")
    z = reconstruction_elevations(depth, n)
    return Profile(z=z, u=np.zeros_like(z), depth=float(depth), slope=float(slope),
                   sphere_diameter=float(sphere_diameter), bulk_velocity=float("nan"),
                   test_id="flow", reference="a flow not measured", datum=datum,
                   measured_bulk=True)


def reconstructions(test_ids=None, **kw) -> list[Profile]:
    """Reconstructions of the given flume tests (default: all twelve, in the table's order)."""
    ids = [c.test_id for c in flume_cases()] if test_ids is None else list(test_ids)
    return [reconstruction(t, **kw) for t in ids]


def synthetic_profile(z, u, *, depth, slope, sphere_diameter=SPHERE_DIAMETER, test_id="synthetic",
                      reference="synthetic", datum: Datum | None = None) -> Profile:
    """A checked profile from arrays (e.g. a model run at a known R_d, for a twin experiment),
    z above `datum` (None: the crests)."""
    z = np.asarray(z, float)
    u = np.asarray(u, float)
    datum = Datum.of(datum)
    check_profile(z, u, depth=depth, source=test_id, datum=datum,
                  sphere_diameter=sphere_diameter)
    return Profile(z=z, u=u, depth=float(depth), slope=float(slope),
                   sphere_diameter=float(sphere_diameter),
                   bulk_velocity=depth_mean(z, u, depth, datum), test_id=test_id,
                   reference=reference, datum=datum)


def write_profile_csv(profile: Profile, path) -> str:
    """Writes a profile as CSV (header z,u); a reconstruction says so in its first lines."""
    with open(path, "w", newline="") as f:
        if profile.reconstructed:
            f.write(f"# {profile.test_id}: {RECONSTRUCTION_LABEL}, NOT a measurement.\n"
                    f"# u = u* (ln(z/k_s)/0.41 + 8.5), u* = {profile.u_star:.5g} m/s,"
                    f" k_s = {profile.ks:.5g} m, depth mean = U = {profile.bulk_velocity:.5g}"
                    " m/s\n")
        else:
            f.write(f"# {profile.test_id}: measured profile from {profile.reference}\n")
        f.write(f"# {profile.datum.describe()}\n"
                f"# z: m above the datum (H = {profile.depth:g} m); u: m/s\nz,u\n")
        for zi, ui in zip(profile.z, profile.u, strict=True):
            f.write(f"{zi:.8g},{ui:.8g}\n")
    return os.fspath(path)
