"""Sharding a batch of scenes across this process's devices (no change to the user's code).

A vmapped batch (tests x R_d values, say) is split along its leading axis over a one-axis mesh
of the process's own devices (`jax.local_devices()`); jit then partitions the compiled chunk,
each device advancing its own members (members never interact, so there is no communication
inside the loop). A batch whose size is not a multiple of the device count is padded with
copies of its first member, which are dropped from the results.

Several processes (several hosts, or one process per GPU) are JAX's multi-controller runtime:
start every process with `jaxsph run/calibrate --coordinator HOST:PORT --num-processes N
--process-id I` (or under a cluster manager such as SLURM), or call
`jaxsph.distributed.join(jaxsph.distributed.launch_of())` before any JAX computation. Each
process then runs its own slice of the batch's members, sharded over its own devices as here,
and `simulate` gathers the slices after every chunk (jaxsph/distributed.py). No compiled program
spans processes: a global array over other processes' devices could not be read by the host
loop.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def batch_mesh(enabled: bool | None = None) -> Mesh | None:
    """A 1D mesh over this process's devices, or None on one device (or when disabled).

    Args:
      enabled: True/False forces it; None follows the environment variable JAXSPH_SHARD
        ("0" disables) and shards whenever there is more than one device.
    """
    if enabled is None:
        enabled = os.environ.get("JAXSPH_SHARD", "1") != "0"
    devices = jax.local_devices()  # (other processes' devices run their own slices)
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
