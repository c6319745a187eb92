"""The 2D cubic-spline kernel (jaxsph.kernels): normalisation, support, smoothness, gradient factor,
lattice moments, and the SPH gradient of a linear velocity field.

All in float64 (conftest). h = 1.2 d_p throughout, the spec's smoothing length.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from jaxsph import kernels, neighbors
from jaxsph.physics.rates import pair_geometry, velocity_gradient

DP = 0.004
H = 1.2 * DP


def _w(r, h=H):
    return float(kernels.w(jnp.asarray(r, jnp.float64), h))


def _lattice_offsets(dp=DP, h=H):
    """r_ab = r_a - r_b from a particle a at the origin to every b of a square lattice of spacing
    dp around the support (b = a included: it adds W(0) to the zeroth moment, 0 to the others)."""
    n = int(np.ceil(2 * h / dp)) + 1
    i = np.arange(-n, n + 1)
    xx, zz = np.meshgrid(i * dp, i * dp, indexing="ij")
    return -np.stack([xx.ravel(), zz.ravel()], -1)


def _lattice_moments(dp=DP, h=H):
    rab = _lattice_offsets(dp, h)
    r = np.linalg.norm(rab, axis=1)
    w = np.asarray(kernels.w(jnp.asarray(r), h))
    f = np.asarray(kernels.grad_factor(jnp.asarray(r), h))
    vol = dp * dp
    m0 = vol * np.sum(w)
    m1 = vol * np.sum(rab * w[:, None], 0)
    m_grad = vol * np.einsum("bi,bj->ij", rab, f[:, None] * rab)  # sum V r_ab (x) grad_a W_ab
    return m0, m1, m_grad


@pytest.mark.parametrize("h", [1.2 * 0.002, 1.2 * 0.004, 1.0])
def test_kernel_integrates_to_one_over_the_plane(h):
    # 2 pi int_0^2h W(r) r dr, split at the branch point q = 1 so quad sees smooth pieces
    f = lambda r: 2.0 * np.pi * r * _w(r, h)  # noqa: E731
    total = integrate.quad(f, 0.0, h, epsabs=0, epsrel=1e-13)[0]
    total += integrate.quad(f, h, 2.0 * h, epsabs=0, epsrel=1e-13)[0]
    assert total == pytest.approx(1.0, abs=1e-12)  # quadrature round-off only


def test_kernel_and_gradient_vanish_at_and_beyond_two_h():
    r = jnp.asarray(H * np.array([2.0, 2.0 + 1e-12, 2.1, 3.0, 10.0]))
    assert np.all(np.asarray(kernels.w(r, H)) == 0.0)  # exactly zero, not just small
    assert np.all(np.asarray(kernels.grad_factor(r, H)) == 0.0)


def test_kernel_is_positive_inside_the_support():
    r = jnp.asarray(H * np.linspace(0.0, 2.0, 2001)[:-1])  # [0, 2h)
    w = np.asarray(kernels.w(r, H))
    assert np.all(w > 0.0)
    # and the gradient factor points inwards (W decreases with r) for r > 0
    assert np.all(np.asarray(kernels.grad_factor(r[1:], H)) < 0.0)


@pytest.mark.parametrize("q0", [1.0, 2.0])
def test_kernel_and_its_radial_derivative_are_continuous_at_the_branch_points(q0):
    dwdr = jax.grad(lambda r: kernels.w(r, H))
    eps = 1e-9
    lo, hi = (q0 - eps) * H, (q0 + eps) * H
    scale_w = float(kernels.sigma(H))
    scale_d = scale_w / H
    # a jump would show as O(1) in these units; continuity leaves O(eps) (W' is bounded)
    assert abs(_w(hi) - _w(lo)) / scale_w < 1e-8
    assert abs(float(dwdr(hi)) - float(dwdr(lo))) / scale_d < 1e-8
    # the gradient factor times r is W'(r) and is continuous too
    f_lo = float(kernels.grad_factor(lo, H)) * lo
    f_hi = float(kernels.grad_factor(hi, H)) * hi
    assert abs(f_hi - f_lo) / scale_d < 1e-8


def test_grad_factor_equals_autodiff_derivative_over_r():
    r = H * np.concatenate([np.linspace(1e-3, 1.999, 400), [0.5, 1.0, 1.5]])
    dwdr = jax.vmap(jax.grad(lambda rr: kernels.w(rr, H)))(jnp.asarray(r))
    f = kernels.grad_factor(jnp.asarray(r), H)
    scale = float(kernels.sigma(H)) / H**2  # the natural unit of F
    np.testing.assert_allclose(np.asarray(f), np.asarray(dwdr) / r, rtol=0, atol=1e-12 * scale)


def test_grad_factor_is_finite_at_zero_distance():
    # F -> sigma/h^2 * (-3) as r -> 0 (W'(r) ~ -3 sigma r / h^2), so a pair at r = 0 is harmless
    f0 = float(kernels.grad_factor(jnp.zeros(()), H))
    assert f0 == pytest.approx(-3.0 * float(kernels.sigma(H)) / H**2, rel=1e-14)


def test_kernel_zeroth_moment_is_one_on_lattice():
    # sum_b V_b W_ab on the square lattice, V_b = d_p^2. Not exactly 1: the lattice sum is a
    # quadrature of the integral. Measured for h = 1.2 d_p: 1 - 2.43e-4.
    m0, _, _ = _lattice_moments()
    assert m0 == pytest.approx(1.0, abs=5e-4)
    assert m0 == pytest.approx(1.0 - 2.4269e-4, abs=1e-7)  # the measured lattice error, pinned


def test_kernel_first_moment_vanishes_on_lattice():
    # sum_b V_b r_ab W_ab = 0 exactly by the lattice's point symmetry (round-off only)
    _, m1, _ = _lattice_moments()
    np.testing.assert_allclose(m1, 0.0, rtol=0, atol=1e-16)


def test_kernel_gradient_moment_is_minus_identity_on_lattice():
    # sum_b V_b r_ab (x) grad_a W_ab = -I up to the lattice quadrature error. That error is larger
    # than the zeroth moment's: measured -(1 - 9.207e-3) I for h = 1.2 d_p (about 1 %, not 1e-3),
    # so the tolerance is 1.5e-2. The off-diagonal part vanishes by symmetry (round-off only).
    _, _, m_grad = _lattice_moments()
    np.testing.assert_allclose(np.diag(m_grad), -1.0, rtol=0, atol=1.5e-2)
    np.testing.assert_allclose(np.diag(m_grad), -(1.0 - 9.2069e-3), rtol=0, atol=1e-7)  # pinned
    assert abs(m_grad[0, 1]) < 1e-15 and abs(m_grad[1, 0]) < 1e-15
    assert m_grad[0, 0] == pytest.approx(m_grad[1, 1], abs=1e-15)  # isotropic: 90 deg symmetry


@functools.partial(jax.jit, static_argnames="cfg")
def _sph_gradient(pos, vel, active, length, cfg):
    nbrs = neighbors.build(pos, active, length, cfg)
    pairs = pair_geometry(pos, nbrs, length, cfg)
    # V_b = d_p^2 exactly (m / rho would carry the hydrostatic density variation)
    volume = jnp.full(pos.shape[0], cfg.dp**2, pos.dtype)
    grad, _, _ = velocity_gradient(vel, volume, pairs)
    return grad, nbrs.flags


G_LINEAR = np.array([[0.3, -1.7], [2.1, 0.4]])  # du/dx, du/dz; dw/dx, dw/dz [1/s]


@pytest.fixture(scope="module")
def linear_field_gradient(small_channel):
    """SPH velocity gradient [N, 2, 2] of u = G x on the shared channel lattice, interior mask."""
    scene = small_channel
    pos = scene.state.pos
    vel = pos @ jnp.asarray(G_LINEAR).T
    grad, flags = _sph_gradient(pos, vel, scene.tags.active, scene.params.length, scene.cfg)
    assert int(flags) == 0
    p = np.asarray(pos)
    length = float(scene.params.length)
    # interior: at least 2h from the periodic seam (u = G x is not periodic) and from the top
    # (z = H) and bottom (lowest bed row) of the lattice
    two_h = 2.0 * scene.cfg.h
    inner = (
        (p[:, 0] >= two_h) & (p[:, 0] <= length - two_h)
        & (p[:, 1] >= p[:, 1].min() + two_h) & (p[:, 1] <= p[:, 1].max() - two_h)
    )
    return np.asarray(grad).reshape(-1, 2, 2), inner


def test_sph_gradient_of_linear_field_equals_lattice_moment_times_g(linear_field_gradient):
    # (du_i/dx_j)_a = sum_b V_b (u_b - u_a)_i (grad_a W_ab)_j = -G_ik M_kj for u = G x, with M the
    # lattice gradient moment. The first moment does not enter (u_b - u_a = -G r_ab has no
    # constant part), so on the symmetric lattice the result is G M' with M' = -M = (1 - 9.2e-3) I
    # to round-off (1e-12), the same at every interior particle.
    grad, inner = linear_field_gradient
    assert inner.sum() == 252  # 36 columns x 7 rows of interior particles
    _, _, m_grad = _lattice_moments()
    expected = -G_LINEAR @ m_grad
    np.testing.assert_allclose(grad[inner], np.broadcast_to(expected, grad[inner].shape),
                               rtol=0, atol=1e-12)


def test_sph_gradient_of_linear_field_is_not_exact_on_lattice(linear_field_gradient):
    # What the brief expected to be exact to 1e-10 is 0.92 % low: the kernel gradient moment on a
    # square lattice with h = 1.2 d_p is -(1 - 9.207e-3) I, not -I (see the test above). The
    # gradient is exact only up to that uniform factor; a renormalised (corrected) kernel
    # gradient would remove it.
    grad, inner = linear_field_gradient
    ratio = grad[inner] / G_LINEAR
    np.testing.assert_allclose(ratio, 1.0 - 9.2069e-3, rtol=0, atol=1e-7)


def test_fused_pair_sums_equal_the_sums_and_carry_their_derivatives():
    """rates.pair_sums (one fused reduction with a custom JVP) against jnp.sum over the
    neighbour axis: values, a reverse-mode gradient and a batched (vmap) call."""
    from jaxsph.physics.rates import pair_sums

    rng = np.random.default_rng(3)
    a, b = (jnp.asarray(rng.normal(size=(24, 37))) for _ in range(2))

    def loss(fn, a, b):
        s1, s2 = fn(a * b, jnp.sin(a))
        return jnp.sum(s1**2 * s2)

    fused = lambda x, y: pair_sums(x, y)  # noqa: E731
    plain = lambda x, y: (jnp.sum(x, 0), jnp.sum(y, 0))  # noqa: E731
    for s, r in zip(fused(a, b), plain(a, b), strict=True):
        np.testing.assert_allclose(s, r, rtol=1e-13)
    for g, r in zip(jax.grad(functools.partial(loss, fused), (0, 1))(a, b),
                    jax.grad(functools.partial(loss, plain), (0, 1))(a, b), strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-12)
    batched = jax.vmap(lambda x: pair_sums(x, 2 * x)[1])(jnp.stack([a, b]))
    np.testing.assert_allclose(batched, 2 * jnp.stack([jnp.sum(a, 0), jnp.sum(b, 0)]), rtol=1e-13)
