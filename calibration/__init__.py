"""Automatic calibration of the effective roughness height R_d (spec section 8).

Imports only the public API of `jaxsph`. The pieces:

    data      reference profiles: measured files (CSV z,u / HDF5 z, u) and the twelve flume tests'
              log-law RECONSTRUCTIONS from their measured bulk velocity
    losses    velocity MAE over the depth and its lower 20 % / middle 60 % / upper 20 %, du/dz MAE,
              bulk-velocity error (jnp, differentiable)
    models    model levels behind one interface: ColumnModel (continuum or lattice column),
              SphModel (the 2D particle solver, sph.py)
    fit       sweep (vectorised, refined) and descend (optax adam, bounded R_d)
    ensemble  ensembles of long 2D runs, bucketed by size, checkpointed (the 2D calibration)
    multifidelity  the 2D calibration, one path for its three methods (calibrate_2d): the
              lattice column corrected by a few 2D stages (search), Newton on the 2D runs'
              own derivative (search, method "gradient") and the plain 2D sweep (sweep2d);
              `jaxsph calibrate --model sph`
    analysis  power laws R_d/H = a H^b, R_d/H against u* per slope, R_d/(S0 H) against u*
    plots     the study's figures
    cli       `jaxsph calibrate`

    from calibration import ColumnModel, reconstructions, sweep, fit_study
    results = sweep(ColumnModel(), reconstructions())   # all twelve tests, one batch per stage
    study = fit_study(results)
"""

from calibration.analysis import PowerLaw, fit_power_law, fit_study
from calibration.data import (
    RECONSTRUCTION,
    Profile,
    ProfileError,
    load_profile,
    reconstruction,
    reconstructions,
    synthetic_profile,
    write_profile_csv,
)
from calibration.ensemble import EnsembleSettings, run_ensemble
from calibration.fit import Calibration, calibrate, descend, sweep
from calibration.models import ColumnModel, Evaluation, Targets, make_targets
from calibration.multifidelity import calibrate as calibrate_2d
from calibration.multifidelity import search, sweep2d
from calibration.sph import SphModel

__all__ = [
    "RECONSTRUCTION", "Calibration", "ColumnModel", "EnsembleSettings", "Evaluation", "PowerLaw",
    "Profile", "ProfileError", "SphModel", "Targets", "calibrate", "calibrate_2d", "descend",
    "fit_power_law", "fit_study", "load_profile", "make_targets", "reconstruction",
    "reconstructions", "run_ensemble", "search", "sweep", "sweep2d", "synthetic_profile",
    "write_profile_csv",
]
