"""The sub-particle-scale closure (jaxsph.physics.turbulence): mixing length (Eqs. 9, 10),
strain-rate magnitude, the three eddy-viscosity models (Eqs. 7, 8), the SPS stress (Eqs. 4 to 6),
and finite gradients at zero strain. Pointwise functions, float64 (conftest).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import Config
from jaxsph.physics.turbulence import (
    KAPPA,
    TURBULENCE_MODELS,
    check_turbulence_model,
    eddy_viscosity,
    mixing_length,
    sps_stress_over_rho,
    strain_rate_magnitude,
)

DEPTH = 0.05  # H [m]
DP = 0.002  # d_p [m]
Z_IN = np.linspace(0.0, DEPTH, 501)[1:-1]  # strictly inside (0, H)
# near the surface sqrt(1 - z/H) amplifies the round-off of 1 - z/H by H / (2 (H - z)): 250 x eps
# (5.6e-14) at the last point z = 0.998 H (measured 1.3e-14), hence 1e-13, not a few eps
RTOL_LM = 1e-13


def test_mixing_length_without_wake_is_eq_10():
    lm = np.asarray(mixing_length(jnp.asarray(Z_IN), DEPTH, 0.0))
    want = KAPPA * Z_IN * np.sqrt(1.0 - Z_IN / DEPTH)
    np.testing.assert_allclose(lm, want, rtol=RTOL_LM, atol=0)
    assert KAPPA == 0.41


def test_mixing_length_with_wake_is_eq_9():
    pi_wake = 0.2
    xi = Z_IN / DEPTH
    want = DEPTH * KAPPA * np.sqrt(1.0 - xi) / (1.0 / xi + np.pi * pi_wake * np.sin(np.pi * xi))
    lm = np.asarray(mixing_length(jnp.asarray(Z_IN), DEPTH, pi_wake))
    np.testing.assert_allclose(lm, want, rtol=RTOL_LM, atol=0)
    # the wake shortens l_m in the outer flow: Eq. 9 lies below Eq. 10 inside (0, H)
    assert np.all(lm < KAPPA * Z_IN * np.sqrt(1.0 - xi))


@pytest.mark.parametrize("wake", [0.0, 0.2])
def test_mixing_length_is_zero_outside_the_flow_depth(wake):
    z = np.array([-0.01, -1e-9, 0.0, DEPTH, DEPTH + 1e-9, 2.0 * DEPTH])
    assert np.all(np.asarray(mixing_length(jnp.asarray(z), DEPTH, wake)) == 0.0)  # exactly


@pytest.mark.parametrize("shear", [-37.0, -0.5, 1e-3, 2.5, 80.0])
def test_strain_rate_magnitude_is_abs_shear_in_simple_shear(shear):
    s = float(strain_rate_magnitude(0.0, shear, 0.0, 0.0))
    assert s == pytest.approx(abs(shear), rel=1e-14)  # the eps = 1e-30 guard is invisible here


def test_strain_rate_magnitude_is_sqrt_two_s_ij_s_ij_in_general():
    rng = np.random.default_rng(5)
    grads = rng.normal(0.0, 10.0, (200, 2, 2))  # [[du/dx, du/dz], [dw/dx, dw/dz]]
    sym = 0.5 * (grads + np.swapaxes(grads, 1, 2))
    want = np.sqrt(2.0 * np.einsum("nij,nij->n", sym, sym))
    args = (grads[:, 0, 0], grads[:, 0, 1], grads[:, 1, 0], grads[:, 1, 1])
    got = np.asarray(strain_rate_magnitude(*map(jnp.asarray, args)))
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)
    # rotation (antisymmetric gradient) carries no strain
    assert float(strain_rate_magnitude(0.0, 3.0, -3.0, 0.0)) == pytest.approx(0.0, abs=1e-14)


def test_mixing_length_eddy_viscosity_is_lm_squared_times_strain():
    strain = np.linspace(0.1, 50.0, Z_IN.size)
    for wake in (0.0, 0.2):
        got = np.asarray(eddy_viscosity("mixing-length", jnp.asarray(strain), jnp.asarray(Z_IN),
                                        depth=DEPTH, dp=DP, wake=wake))
        lm = np.asarray(mixing_length(jnp.asarray(Z_IN), DEPTH, wake))
        np.testing.assert_allclose(got, lm**2 * strain, rtol=1e-14, atol=0)  # Eq. 8, same l_m


def test_smagorinsky_eddy_viscosity_is_cs_dp_squared_times_strain():
    strain = np.linspace(0.1, 50.0, Z_IN.size)
    got = np.asarray(eddy_viscosity("smagorinsky", jnp.asarray(strain), jnp.asarray(Z_IN),
                                    depth=DEPTH, dp=DP))
    np.testing.assert_allclose(got, (0.15 * DP) ** 2 * strain, rtol=1e-14, atol=0)  # Eq. 7
    # independent of z, and far smaller than the mixing length's in the bulk of the flow: the
    # paper's reported failure of this model for these flows starts here
    lm_mid = float(mixing_length(jnp.asarray(0.5 * DEPTH), DEPTH))
    assert (0.15 * DP) ** 2 < 1e-2 * lm_mid**2


def test_no_turbulence_model_gives_zero_eddy_viscosity():
    strain = jnp.linspace(0.0, 50.0, 7)
    got = np.asarray(eddy_viscosity("none", strain, jnp.full(7, 0.01), depth=DEPTH, dp=DP))
    assert got.shape == (7,) and np.all(got == 0.0)


def test_unknown_turbulence_model_raises_naming_the_choices():
    with pytest.raises(ValueError, match="k-epsilon") as info:
        eddy_viscosity("k-epsilon", jnp.ones(3), jnp.ones(3), depth=DEPTH, dp=DP)
    for name in TURBULENCE_MODELS:
        assert name in str(info.value)
    with pytest.raises(ValueError, match="smagorinsky"):
        check_turbulence_model("Smagorinsky")  # names are exact, not case-folded


def test_config_rejects_an_unknown_turbulence_model_eagerly():
    with pytest.raises(ValueError, match="mixing-length"):
        Config(dp=DP, capacity=10, nx_cells=3, nz_cells=1, z_min=0.0, turbulence="mixing_length")


def test_sps_stress_in_pure_shear_is_nu_t_times_shear_with_no_isotropic_part():
    nu_t, shear = 3.7e-4, 12.5
    txx, txz, tzz = (float(t) for t in sps_stress_over_rho(nu_t, 0.0, shear, 0.0, 0.0))
    assert txz == pytest.approx(nu_t * shear, rel=1e-15)  # tau_xz / rho = nu_t du/dz
    assert txx == 0.0 and tzz == 0.0  # div u = 0, so k = 0 (Eq. 6) and S_xx = S_zz = 0


def test_sps_isotropic_part_follows_eq_6_as_printed():
    # the spec's Choice: k = nu_t (du_i/dx_i + du_j/dx_j) = 2 nu_t div u, so for a pure
    # dilatation du/dx = dw/dz = d the trace of tau / rho is 2 nu_t (2 d) - 2 (2/3) 2 nu_t (2 d)
    nu_t, d = 2.0e-4, 0.3
    txx, txz, tzz = (float(t) for t in sps_stress_over_rho(nu_t, d, 0.0, 0.0, d))
    k = 2.0 * nu_t * (2.0 * d)
    assert txx == pytest.approx(2.0 * nu_t * d - (2.0 / 3.0) * k, rel=1e-14)
    assert tzz == pytest.approx(txx, rel=1e-15) and txz == 0.0


def _nu_t_of_gradient(model, z):
    def fn(g):  # g = (du/dx, du/dz, dw/dx, dw/dz)
        strain = strain_rate_magnitude(*g)
        return eddy_viscosity(model, strain, z, depth=DEPTH, dp=DP)

    return fn


@pytest.mark.parametrize("model", TURBULENCE_MODELS)
def test_eddy_viscosity_gradient_is_finite_at_zero_strain(model):
    grad = jax.jit(jax.grad(_nu_t_of_gradient(model, jnp.asarray(0.01))))(jnp.zeros(4))
    assert np.all(np.isfinite(np.asarray(grad)))
    # |S| = sqrt(2 S:S + 1e-30) is flat at zero strain, so the gradient is 0, not NaN
    np.testing.assert_allclose(np.asarray(grad), 0.0, rtol=0, atol=1e-12)


def test_sps_stress_gradient_is_finite_at_zero_strain():
    def txz_of_gradient(g):
        nu_t = _nu_t_of_gradient("mixing-length", jnp.asarray(0.01))(g)
        return sps_stress_over_rho(nu_t, *g)[1]

    grad_fn = jax.jit(jax.grad(txz_of_gradient))
    assert np.all(np.isfinite(np.asarray(grad_fn(jnp.zeros(4)))))
    # away from zero it matches central differences (the closure is smooth there); step 1e-6 on
    # entries of order 1 to 10: truncation ~1e-12 and round-off ~1e-10 relative
    g0 = jnp.asarray([0.1, 7.0, -0.4, -0.1])
    eps = 1e-6
    shifts = eps * jnp.eye(4)
    values = jax.jit(jax.vmap(txz_of_gradient))(jnp.concatenate([g0 + shifts, g0 - shifts]))
    fd = (values[:4] - values[4:]) / (2 * eps)
    np.testing.assert_allclose(np.asarray(grad_fn(g0)), np.asarray(fd), rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("model", TURBULENCE_MODELS)
def test_pair_eddy_viscosity_per_pair_equals_the_closure_to_float32_round_off(model):
    # the pair pass's rearranged closure (one division, no square root) against
    # pair_eddy_viscosity, in float32 as a run computes it: strains from 0 (a dummy wall) to
    # 10^3 1/s, midpoints below the bed (the no-slip wall's mirror), inside and above the flow
    from jaxsph.physics.turbulence import pair_eddy_viscosity, pair_eddy_viscosity_per_pair

    rng = np.random.default_rng(0)
    f32 = np.float32
    sa = np.where(rng.random(4000) < 0.1, 0.0, 10.0 ** rng.uniform(-15, 3, 4000)).astype(f32)
    sb = (10.0 ** rng.uniform(-15, 3, 4000)).astype(f32)
    z = rng.uniform(-0.2 * DEPTH, 1.2 * DEPTH, 4000).astype(f32)
    kw = dict(depth=f32(DEPTH), dp=DP, wake=f32(0.2), cs=0.15)
    ref = pair_eddy_viscosity(model, sa, sb, z, **kw)
    got = pair_eddy_viscosity_per_pair(model, sa, sb, z, **kw)
    assert got.dtype == ref.dtype == np.float32 and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=2e-6, atol=0)  # a few float32 ulps


def test_pair_eddy_viscosity_per_pair_has_a_finite_derivative_where_both_strains_vanish():
    # reverse mode through the pair pass's closure in float32 (the calibration's 2D gradient):
    # a pair of two zero strains (bed particles, padded slots) gives nu = 0 and a zero, not NaN,
    # derivative with respect to its midpoint and the depth, which reach the positions; where
    # the strains are positive the derivative is the closure's
    from jaxsph.physics.turbulence import pair_eddy_viscosity, pair_eddy_viscosity_per_pair

    f32 = np.float32
    sa = jnp.asarray([0.0, 0.0, 1e-15, 3.0, 40.0], f32)
    sb = jnp.asarray([0.0, 5.0, 1e-15, 3.0, 0.5], f32)
    z = jnp.asarray([0.01, 0.02, 0.03, -0.004, 0.045], f32)

    def total(fn, argnums):
        return jax.grad(lambda a, b, zz, d: jnp.sum(fn("mixing-length", a, b, zz, depth=d, dp=DP,
                                                          wake=f32(0.2))),
                        argnums=argnums)(sa, sb, z, f32(DEPTH))

    dz, ddepth = total(pair_eddy_viscosity_per_pair, (2, 3))
    assert np.all(np.isfinite(dz)) and np.isfinite(ddepth)
    assert dz[0] == 0.0  # (both strains zero)
    da, db, dz_ref, _ = total(pair_eddy_viscosity, (0, 1, 2, 3))
    da_new, db_new = total(pair_eddy_viscosity_per_pair, (0, 1))
    # (float32 derivatives of differently arranged formulas: measured up to 1.5e-5 apart)
    np.testing.assert_allclose(dz[2:], dz_ref[2:], rtol=1e-4)
    np.testing.assert_allclose(da_new[2:], da[2:], rtol=1e-4)
    np.testing.assert_allclose(db_new[2:], db[2:], rtol=1e-4)


@pytest.mark.parametrize("model", ["mixing-length", "smagorinsky"])
@pytest.mark.parametrize("per_pair", [False, True], ids=["closure", "per-pair"])
def test_pair_eddy_viscosity_has_a_zero_derivative_where_both_strains_vanish_in_float32(model,
                                                                                        per_pair):
    # both forms of the pair closure (the 2D pass's and the columns') and both models, reverse
    # mode in float32: at S_a = S_b = 0 the harmonic mean is 0 and so is its derivative with
    # respect to every input (a maximum-guarded division gave NaN here), and away from it the
    # derivative is the harmonic mean's own, 2 S_b^2 / (S_a + S_b)^2 times the closure's factor
    from jaxsph.physics.turbulence import (
        harmonic_mean,
        pair_eddy_viscosity,
        pair_eddy_viscosity_per_pair,
    )

    fn = pair_eddy_viscosity_per_pair if per_pair else pair_eddy_viscosity
    f32 = np.float32
    sa = jnp.asarray([0.0, 0.0, 2.0], f32)
    sb = jnp.asarray([0.0, 5.0, 3.0], f32)
    z = jnp.asarray([0.01, 0.02, 0.03], f32)

    def total(a, b, zz, d):
        return jnp.sum(fn(model, a, b, zz, depth=d, dp=DP, wake=f32(0.2)))

    grads = jax.grad(total, argnums=(0, 1, 2, 3))(sa, sb, z, f32(DEPTH))
    assert all(np.all(np.isfinite(g)) for g in grads)
    da, db, dz, _ = (np.asarray(g) for g in grads)
    assert da[0] == db[0] == dz[0] == 0.0
    hm_da, hm_db = jax.grad(lambda a, b: jnp.sum(harmonic_mean(a, b)), argnums=(0, 1))(sa, sb)
    np.testing.assert_array_equal(np.asarray(hm_da)[0], 0.0)
    np.testing.assert_allclose(np.asarray(hm_da)[1:], 2 * sb[1:] ** 2 / (sa[1:] + sb[1:]) ** 2,
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hm_db)[1:], 2 * sa[1:] ** 2 / (sa[1:] + sb[1:]) ** 2,
                               rtol=1e-6)
    # the closure's factor: nu_t / harmonic mean at the third pair, the same for da
    factor = fn(model, sa[2:], sb[2:], z[2:], depth=f32(DEPTH), dp=DP, wake=f32(0.2)) / 2.4
    np.testing.assert_allclose(da[2], factor[0] * 2 * 9 / 25, rtol=1e-5)
