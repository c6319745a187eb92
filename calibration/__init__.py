"""Automatic calibration of the effective roughness height R_d (spec section 8).

Imports only the public API of `jaxsph`. The pieces:

    data      reference profiles: measured files (CSV z,u / HDF5 z, u) and the twelve flume tests'
              log-law RECONSTRUCTIONS from their measured bulk velocity
    losses    velocity MAE over the depth and its lower 20 % / middle 60 % / upper 20 %, du/dz MAE,
              bulk-velocity error (jnp, differentiable)
    models    model levels behind one interface: ColumnModel (continuum or lattice column),
              SphModel (the 2D particle solver, sph.py)
    fit       sweep (vectorised, refined) and descend (optax adam, bounded R_d)
    ensemble  ensembles of long 2D runs, bucketed by size, checkpointed (a package: settings,
              buckets, run, observe, asymptote, result)
    calibrate2d  the 2D calibration, one loop for its three methods (calibrate_2d, search,
              sweep2d; `jaxsph calibrate --model sph`), which go down to
    methods2d   what each method makes of a stage: CorrectedColumn ("multifidelity"), Newton
              ("gradient"), Sweep; their models in
    corrected   the lattice column corrected by the 2D runs, and
    newton      the Newton step on the runs' own tangents, with the data's interval
    resolution  the resolution ladder: R_d against d_p and its d_p -> 0 limit
    curves, laws, validation, predict  laws of R_d across tests, checked on tests they did
              not see, and R_d for a flow that was not measured (`jaxsph predict`)
    analysis  power laws R_d/H = a H^b, R_d/H against u* per slope, R_d/(S0 H) against u*
    plots     the study's figures
    cli, cli_2d, law_cli  `jaxsph calibrate` (the column levels, --model sph, --law)
    outputs   what a calibration writes: calibration.csv, fit.json, the table

    from calibration import ColumnModel, reconstructions, sweep, fit_study
    results = sweep(ColumnModel(), reconstructions())   # all twelve tests, one batch per stage
    study = fit_study(results)
"""

from calibration.analysis import PowerLaw, fit_power_law, fit_study
from calibration.calibrate2d import calibrate as calibrate_2d
from calibration.calibrate2d import search, sweep2d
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
from calibration.sph import SphModel

__all__ = [
    "RECONSTRUCTION", "Calibration", "ColumnModel", "EnsembleSettings", "Evaluation", "PowerLaw",
    "Profile", "ProfileError", "SphModel", "Targets", "calibrate", "calibrate_2d", "descend",
    "fit_power_law", "fit_study", "load_profile", "make_targets", "reconstruction",
    "reconstructions", "run_ensemble", "search", "sweep", "sweep2d", "synthetic_profile",
    "write_profile_csv",
]
