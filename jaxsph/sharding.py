"""Sharding a batch of scenes across all visible devices (no change to the user's code).

A vmapped batch (tests x R_d values, say) is split along its leading axis over a one-axis device
mesh; jit then partitions the compiled chunk, each device advancing its own members (members never
interact, so there is no communication inside the loop). A batch whose size is not a multiple of
the device count is padded with copies of its first member, which are dropped from the results.

On several hosts, call `jax.distributed.initialize()` first (the command line does so when
JAX_COORDINATOR_ADDRESS is set); `jax.devices()` then lists every host's devices and the same code
shards across all of them.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def batch_mesh(enabled: bool | None = None) -> Mesh | None:
    """A 1D mesh over all devices, or None on one device (or when disabled).

    Args:
      enabled: True/False forces it; None follows the environment variable JAXSPH_SHARD
        ("0" disables) and shards whenever there is more than one device.
    """
    if enabled is None:
        enabled = os.environ.get("JAXSPH_SHARD", "1") != "0"
    devices = jax.devices()
    if not enabled or len(devices) < 2:
        return None
    return Mesh(np.asarray(devices), ("batch",))


def padded_size(size: int, mesh: Mesh | None) -> int:
    if mesh is None:
        return size
    n = mesh.devices.size
    return -(-size // n) * n


def pad_batch(tree, size: int, target: int):
    """Pads every leaf's leading axis from `size` to `target` with copies of member 0."""
    if target == size:
        return tree

    def pad(a):
        a = jnp.asarray(a)
        extra = jnp.broadcast_to(a[:1], (target - size,) + a.shape[1:])
        return jnp.concatenate([a, extra])

    return jax.tree.map(pad, tree)


def unpad_batch(tree, size: int):
    return jax.tree.map(lambda a: a[:size], tree)


def shard(tree, mesh: Mesh | None):
    """Places every leaf split along its leading (batch) axis over the mesh."""
    if mesh is None:
        return tree
    spec = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree.map(lambda a: jax.device_put(a, spec), tree)
