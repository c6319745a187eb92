"""Gradients through the particle solver match finite differences (short rollouts, float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph.integrate import init_carry, make_chunk
from jaxsph.state import FLUID

# R_d away from the kinks of W_d (where a strip edge z +- d_p/2 meets the crest)
SMALL = dict(depth=0.04, slope=0.004, rd=0.011, dp=0.004, datum="bed")


def _loss_fn(scene, n_blocks=1):
    chunk = make_chunk(scene.cfg, n_blocks)
    fluid = (scene.tags.kind == FLUID) & scene.tags.active

    def loss(rd, slope):
        params = scene.params._replace(rd=rd, slope=slope)
        carry = init_carry(scene.state, scene.tags, params, 1.0)
        out = chunk(carry, params)
        u = out.state.vel[:, 0]
        return jnp.sum(jnp.where(fluid, u, 0.0)) / jnp.sum(fluid)

    return jax.jit(loss)


@pytest.mark.parametrize(
    "dt", [pytest.param(None, marks=pytest.mark.slow), 5e-5], ids=["cfl-dt", "fixed-dt"]
)
def test_gradient_of_rollout_loss_matches_central_differences(dt):
    """Guards reverse-mode gradients through 30 steps against central differences (the CFL-step
    variant is slow, about 45 s: its reverse pass compiles apart from the fixed step's)."""
    scene = jaxsph.channel(**SMALL, velocity=lambda z: 0.3 * np.ones_like(z), dt=dt)
    # 30 predictor-corrector steps of the default (consistent) scheme; the differences take the
    # loss from the same compiled program as the gradient (one compilation, not two)
    value_and_grad = jax.jit(jax.value_and_grad(_loss_fn(scene), argnums=(0, 1)))

    def loss(rd, slope):
        return value_and_grad(rd, slope)[0]

    rd, slope = scene.params.rd, scene.params.slope
    g_rd, g_slope = value_and_grad(rd, slope)[1]
    eps = 1e-6
    fd_rd = (loss(rd + eps, slope) - loss(rd - eps, slope)) / (2 * eps)
    fd_slope = (loss(rd, slope + eps) - loss(rd, slope - eps)) / (2 * eps)
    assert abs(float(g_rd)) > 1e-3  # R_d matters through the drag
    assert float(g_rd) == pytest.approx(float(fd_rd), rel=1e-5)
    assert float(g_slope) == pytest.approx(float(fd_slope), rel=1e-5)


@pytest.mark.slow  # (48 s on a busy 2-core CPU, most of it compiling the reverse pass)
def test_gradient_through_the_consistent_scheme_matches_central_differences():
    """Guards gradients with respect to R_d, S0 and H through the consistent scheme's surface
    ghosts, corrected gradients, density diffusion and shifting (about 48 s, most of it
    compiling the reverse pass). Scheme "consistent": the surface ghosts (chosen by a sort,
    positions mirrored about the traced depth), the corrected gradients, density diffusion and
    the capped shifting all let the gradient with respect to R_d, S0 and H through."""
    scene = jaxsph.channel(**SMALL, velocity=lambda z: 0.3 * np.ones_like(z), dt=5e-5,
                           scheme="consistent", integrator="leapfrog", jitter=0.1, max_neighbors=28)
    chunk = make_chunk(scene.cfg, 1)
    fluid = (scene.tags.kind == FLUID) & scene.tags.active

    @jax.jit
    def loss(rd, slope, depth):
        params = scene.params._replace(rd=rd, slope=slope, depth=depth)
        out = chunk(init_carry(scene.state, scene.tags, params, 1.0), params)
        return jnp.sum(jnp.where(fluid, out.state.vel[:, 0], 0.0)) / jnp.sum(fluid)

    x = (scene.params.rd, scene.params.slope, scene.params.depth)
    grads = jax.grad(loss, argnums=(0, 1, 2))(*x)
    eps = 1e-6
    for k, g in enumerate(grads):
        up = [v + eps * (i == k) for i, v in enumerate(x)]
        dn = [v - eps * (i == k) for i, v in enumerate(x)]
        fd = (loss(*up) - loss(*dn)) / (2 * eps)
        assert float(g) == pytest.approx(float(fd), rel=1e-5, abs=1e-9), k
    assert abs(float(grads[0])) > 1e-3  # R_d matters through the drag
