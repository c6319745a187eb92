"""What a calibration writes: calibration.csv, fit.json, calibrated.json, the reference
profiles, resolution.csv, profiles_2d.csv, the figures, and the printed table (docs/guide.md
explains every column).
"""

from __future__ import annotations

import csv
import json
import os

# calibration.csv's first columns (the spec's), in this order
COLUMNS = ("test_id", "role", "R_d", "R_d/H", "U_model", "U_data", "mae_u", "mae_u_lower",
           "mae_u_middle", "mae_u_upper", "mae_dudz", "bulk_error", "model", "method", "loss",
           "seconds", "reference", "depth", "slope", "u_star", "converged", "note")


def write_csv(results, path):
    """calibration.csv: COLUMNS first (the spec's), then what each row says beyond them (the
    datum, what was fitted, the intervals) in first-seen order."""
    extra = [k for r in results for k in r.row() if k not in COLUMNS]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS) + list(dict.fromkeys(extra)))
        w.writeheader()
        for r in results:
            w.writerow(r.row())
    return path


def write_outputs(out, profiles, results, study) -> list:
    """Writes what every calibration leaves in OUT: the reference profiles, calibration.csv,
    fit.json (the study), calibrated.json ({test_id: R_d [m]}) and the study's figures, whose
    paths it returns."""
    from calibration import data, plots

    for p in profiles:
        data.write_profile_csv(p, os.path.join(out, f"reference_{p.test_id}.csv"))
    write_csv(results, os.path.join(out, "calibration.csv"))
    with open(os.path.join(out, "fit.json"), "w") as f:
        json.dump(_json_safe(study), f, indent=2)
    with open(os.path.join(out, "calibrated.json"), "w") as f:
        json.dump(_json_safe(calibrated_table(results, study)), f, indent=1)
    return plots.study_figures(results, study, out)


def calibrated_table(results, study) -> dict:
    """calibrated.json: the R_d of each test with what they are the R_d of (the format of the
    tables `jaxsph run` takes its default R_d from, jaxsph/data/calibrated*.json)."""
    settings = study.get("settings", {})
    keep = ("model", "method", "loss", "datum", "datum_offset", "dp", "scheme")
    table = {"source": " ".join(["jaxsph calibrate"] + [f"{k}={settings[k]}" for k in keep
                                                         if k in settings]),
             **{k: settings[k] for k in keep if k in settings}}
    if settings.get("model") == "sph":
        from jaxsph.state import near_bed_options

        table["near_bed"] = near_bed_options(settings["scheme"], **{
            k: settings.get(k) for k in ("wall", "sps", "drag_points")})
    table["R_d"] = {r.profile.test_id: r.rd for r in results}
    return table


def meaning(profiles, loss) -> dict:
    """What the outputs' H, z, U and R_d mean (fit.json's settings)."""
    from calibration import losses
    from jaxsph.datum import Datum

    datum = profiles[0].datum
    other = Datum("bed") if datum.crest else Datum("crest")
    rec = profiles[0].reconstructed
    return {**datum.as_dict(), "datum_meaning": datum.describe(),
            "loss_fits": losses.describe_loss(loss, rec),
            "U_model": ("the model's mean velocity over H above the datum (the flow below the"
                        " datum, through the sphere tops, not counted; jaxsph/datum.py)"),
            "R_d": ("the thickness of the model's roughness zone: the zero-velocity plane lies R_d"
                    " below the crests" if datum.crest else
                    "the thickness of the model's roughness zone above the zero-velocity plane"),
            "other_datum": other.describe()}


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and x != x:
        return None
    return x


def table(results) -> str:
    """The printed table (a reconstruction is marked as such)."""
    head = (f"{'test':>10} {'role':>4} {'H [m]':>6} {'S0':>6} {'R_d [mm]':>8} {'R_d/H':>7}"
            f" {'U_model':>7} {'U_data':>7} {'MAE_u':>7} {'low':>7} {'mid':>7} {'up':>7}"
            f" {'MAE_dudz':>8} {'s':>6}  reference")
    lines = [head]
    for r in results:
        m, p = r.metrics, r.profile
        ref = "RECONSTRUCTION (log law from U)" if p.reconstructed else f"measured {p.reference}"
        lines.append(
            f"{p.test_id:>10} {p.role:>4} {p.depth:6.3f} {p.slope:6.4f} {1e3 * r.rd:8.3f}"
            f" {r.rd_over_h:7.4f} {m['U_model']:7.4f} {m['U_data']:7.4f} {m['mae_u']:7.4f}"
            f" {m['mae_u_lower']:7.4f} {m['mae_u_middle']:7.4f} {m['mae_u_upper']:7.4f}"
            f" {m['mae_dudz']:8.3f} {r.seconds:6.2f}  {ref}" + ("" if r.ok else "  NOT CONVERGED"))
    return "\n".join(lines)


def write_resolution(out, res, results):
    """resolution.csv (the ladder per test) and rd_vs_dp.png beside calibration.csv."""
    from calibration import plots

    rows = res.rows()
    with open(os.path.join(out, "resolution.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return plots.rd_against_dp(res, results, os.path.join(out, "rd_vs_dp.png"))


def write_profiles_2d(results, path):
    """The 2D runs' row profiles at each answer: test_id, z (above the profile's datum, as in
    the reference profiles; negative in the roughness zone of the crest datum), z_bed (above
    the zero-velocity plane), u, du/dz, tau_xz / rho."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["test_id", "z", "z_bed", "u", "dudz", "tau_xz"])
        for r in results:
            p = r.profile_2d or {}
            keys = ("z_datum", "z", "u", "dudz", "tau")
            for row in zip(*(p.get(k, []) for k in keys), strict=True):
                w.writerow([r.profile.test_id, *(f"{v:.6g}" for v in row)])
    return path
