"""A batch sharded over two (forced host) devices gives the same result as on one device."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import jaxsph
    from jaxsph.batch import sweep
    assert len(jax.devices()) == 2, jax.devices()
    scene = jaxsph.channel(depth=0.04, slope=0.004, rd=0.012, dp=0.004, datum="bed",
                           velocity=lambda z: 0.3 * np.ones_like(z))
    batch = sweep(scene, rd=[0.006, 0.012, 0.018])  # 3 members on 2 devices: padded to 4
    one = jaxsph.simulate(batch, duration=0.003, shard=False)
    two = jaxsph.simulate(batch, duration=0.003, shard=True)
    assert two.state.vel.shape == one.state.vel.shape == (3, scene.cfg.capacity, 2)
    assert len(two.state.vel.sharding.device_set) == 2, two.state.vel.sharding
    np.testing.assert_allclose(np.asarray(two.state.vel), np.asarray(one.state.vel),
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(two.time, one.time)
    np.testing.assert_array_equal(two.steps, one.steps)
    print("SHARDED-OK")
    """
)


@pytest.mark.slow  # (22 to 35 s; the default run must stay under 10 minutes)
def test_sharded_batch_equals_unsharded():
    """Guards a batch sharded over two host devices against the unsharded one (about 30 s, a
    subprocess with its own compilation)."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED-OK" in out.stdout
