"""The gradient method's step: Newton in ln R_d on the 2D flow's own forward-mode derivative, and
the data's interval from its Jacobian.

**The gradient method** (`method="gradient"`, `jaxsph calibrate --model sph --method gradient`)
is the same loop with step 3 replaced: each stage's runs carry their forward-mode derivative
(`jaxsph.tangents`, the particles' paths held: `GRADIENT_TANGENT`), and R_(k+1) is the Newton
step in ln R_d on the 2D flow itself (`newton_minima`); the Jacobian also gives the data's
interval (`data_interval`). Measured on the twelve tests at 4 mm: one stage each, within 0.27 %
of the search's R_d (docs/results.md, "Exact derivatives of the 2D steady flow").
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from calibration.models import comparable_bulk, make_targets, rd_upper

# The gradient method's tangents (`jaxsph.tangents`): the particles' displacements pass no
# derivative. Measured (benchmarks/tangent_convergence.py, docs/results.md "Exact derivatives"):
# the exact tangent grows exponentially through the particles' paths (S003H80 from -20 to
# 1e22 1/s in 20 s, S002H60 to 1e11 in 30 s: the arrangement is chaotic), while with the paths
# held it is stable and within 0.3 to 2.5 % of the central difference of two runs at R_d
# (1 +- 1 %); relaxed over 0.25 s ("relaxed") it is closer (five of six within 1 %) but would
# diverge where a test's paths separate faster than that: a Newton step needs the held paths'
# safety more than the last per cent of its slope.
GRADIENT_TANGENT = {"positions": "frozen", "time_step": "frozen"}
# the stated noise of a reference whose own error is unknown (a reconstruction's measured U, or
# its assumed profile's points), as a fraction of its U, for the data's interval on R_d
DATA_NOISE = 0.01


def newton_minima(stage, j, profile, loss: str, r: float) -> tuple[float, list, dict]:
    """The gradient method's step (module docstring): from one 2D stage with tangents, the next
    R of test j by Newton on the bulk loss's root U(R) = U_data, or Gauss-Newton on the
    profile's least squares (loss "mae": the squared misfit of the same points, whose minimum
    is near the MAE's where the misfit is small), from the members' mean and from each good
    member (at its asymptote and +- its error, as the search's interval). Returns (R_next,
    [R_next of each member variant], the Jacobian's record: dU/dR_d, du/dR_d at the points and
    the data's interval).

    The step is taken in ln R_d: R_next = R exp(-r / (R dU/dR_d)) (Newton on U(ln R)). Why: a
    rough-bed flow's velocities go as ln(z / k_s), so U is nearly linear in ln R_d and a step in
    ln R is nearly exact where a step in R overshoots (on the 5 %-biased stand-in of
    tests/test_calibration_2d.py: three stages in R, two in ln R)."""
    z = np.asarray(profile.z, float)
    t1 = make_targets([profile])
    members = stage.member_u_at(j, z)
    dmembers = stage.member_du_at(j, z)
    bulk = np.asarray(comparable_bulk(t1, jnp.asarray(stage.bulk[j]), jnp.asarray(members)))
    dbulk = np.asarray(comparable_bulk(t1, jnp.asarray(stage.dbulk[j]), jnp.asarray(dmembers)))
    u_ref, b_ref = np.asarray(profile.u, float), float(np.asarray(t1.bulk)[0])

    def step(u, du, b, db):
        """The next R: Newton (or Gauss-Newton) in ln R, the derivatives d/d(ln R) = R d/dR,
        the factor held within [1/4, 4] and R within the sphere."""
        if loss == "bulk":
            dlog = -(b - b_ref) / (r * db)
        else:
            res, j_log = u - u_ref, r * du
            dlog = -float(np.sum(j_log * res) / np.sum(j_log * j_log))
        return float(min(r * np.exp(np.clip(dlog, -np.log(4.0), np.log(4.0))),
                         rd_upper(profile)))

    good = stage.ok[j]
    u, du = members[good].mean(0), dmembers[good].mean(0)
    b, db = float(bulk[good].mean()), float(dbulk[good].mean())
    r_next = step(u, du, b, db)
    err = getattr(stage, "asymptote_err", None)
    err = np.zeros(stage.bulk.shape[1]) if err is None else np.nan_to_num(err[j])
    variants = [step((1 + sg * err[m]) * members[m], dmembers[m],
                     (1 + sg * err[m]) * bulk[m], dbulk[m])
                for m in np.flatnonzero(good)
                for sg in ((0.0, 1.0, -1.0) if err[m] > 0 else (0.0,))]
    jac = {"dU_dRd": db, "du_dRd": du, **data_interval(profile, loss, r_next, u, du, db, b_ref)}
    return r_next, variants, jac


def data_interval(profile, loss: str, r: float, u, du, db: float, b_ref: float) -> dict:
    """The data's interval on R_d from the Jacobian: R_d +- 2 sigma_R with the Gauss-Newton
    variance sigma_R^2 = sigma^2 / (J^T J) (J = dU/dR_d for the bulk loss, du(z_i)/dR_d at the
    reference's points for the profile's). sigma: a measured profile's residual standard
    deviation; for a reconstruction, whose own error is unknown, the stated DATA_NOISE of its U
    (the bulk loss: U's error; the profile loss: each point's)."""
    if loss == "bulk":
        sigma, jj = DATA_NOISE * abs(b_ref), db * db
        what = (f"stated: {100 * DATA_NOISE:g} % of U_data (the measured U's own error is not"
                " known)" if profile.reconstructed else
                f"stated: {100 * DATA_NOISE:g} % of the profile's depth mean")
    else:
        res = np.asarray(u) - np.asarray(profile.u, float)
        jj = float(np.sum(np.asarray(du) ** 2))
        if profile.reconstructed:
            sigma = DATA_NOISE * abs(b_ref)
            what = (f"stated: {100 * DATA_NOISE:g} % of U at each point (a reconstruction's"
                    " error is not known)")
        else:
            sigma = float(np.sqrt(np.sum(res**2) / max(len(res) - 1, 1)))
            what = "the residuals' standard deviation at the 2D run"
    s_r = sigma / np.sqrt(jj) if jj > 0 else np.inf
    return {"R_d_data_lo": r - 2 * s_r, "R_d_data_hi": r + 2 * s_r, "data_sigma": sigma,
            "data_sigma_is": what}
