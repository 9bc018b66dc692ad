"""Every local device through `jax.sharding` (issue 17, item 3).

One `Mesh` over `jax.local_devices()` with a single axis "data". Episodes of a rollout and the rows
of a training batch are split over it, parameters are replicated (XLA's SPMD partitioner inserts the
gradient all-reduce); `train_critic --seeds K` with K a multiple of the device count splits the
seed axis instead (each device trains K / devices whole critics, no communication).

With one device `mesh()` is None and every helper here returns its input unchanged: the
single-device programs are the same programs as before.

`READJAX_DEVICES=1` (or N) uses only the first N local devices (e.g. to compare against one).
Simulated CPU devices for tests: `XLA_FLAGS=--xla_force_host_platform_device_count=8`, set before
jax is imported.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "data"


@functools.lru_cache(maxsize=None)
def _mesh(n: int) -> Mesh | None:
    devices = jax.local_devices()[:n]
    return Mesh(np.array(devices), (AXIS,)) if len(devices) > 1 else None


def mesh() -> Mesh | None:
    """The mesh over the local devices (the first $READJAX_DEVICES of them), or None for one."""
    n = os.environ.get("READJAX_DEVICES", "").strip()
    return _mesh(int(n) if n else len(jax.local_devices()))


def size(m: Mesh | None = None) -> int:
    m = mesh() if m is None else m
    return 1 if m is None else m.devices.size


def replicate(tree, m: Mesh | None = None):
    """`tree` on every device of the mesh (unchanged without one)."""
    m = mesh() if m is None else m
    if m is None:
        return tree
    return jax.device_put(tree, NamedSharding(m, P()))


def shard_leading(tree, m: Mesh | None = None):
    """`tree`'s leading axis split over the mesh (its length must be a multiple of the devices)."""
    m = mesh() if m is None else m
    if m is None:
        return tree
    return jax.device_put(tree, NamedSharding(m, P(AXIS)))


def pad_rows(tree, multiple: int):
    """(tree with its leading axis padded to a multiple of `multiple` by repeating the last row, n)."""
    n = jax.tree.leaves(tree)[0].shape[0]
    pad = -n % multiple
    if pad == 0:
        return tree, n
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], 0), tree), n


def over_rows(fn):
    """fn(tree) -> tree with the leading axis of every leaf being independent rows (episodes):
    the rows are padded to a multiple of the devices, split over them, and the result is cut back.
    Each row's result is its own, so it is the one-device result (to the backend's arithmetic)."""
    def run(tree):
        m = mesh()
        if m is None or any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree)):
            return fn(tree)       # one device, or traced inside an outer jit (which places it)
        padded, n = pad_rows(tree, size(m))
        out = fn(shard_leading(padded, m))
        return jax.tree.map(lambda x: x[:n], out)
    return run


def constrain_rows(x, m: Mesh | None):
    """Inside jit: `x`'s leading axis (a batch) split over `m` where it divides evenly."""
    if m is None or x.shape[0] % size(m):
        return x
    return jax.lax.with_sharding_constraint(x, NamedSharding(m, P(AXIS)))
