"""Every local device, and every process, through `jax.sharding`.

One `Mesh` with a single axis "data": over `jax.local_devices()` in one process, over `jax.devices()`
(every process's devices) once `initialize` has joined several processes into one JAX system.
Episodes of a rollout and the rows of a training batch are split over it, parameters are replicated
(XLA's SPMD partitioner inserts the gradient all-reduce, across processes too); `train_critic
--seeds K` with K a multiple of the device count splits the seed axis instead (each device trains
K / devices whole critics, no communication).

With one device `mesh()` is None and every helper here returns its input unchanged: the
single-device programs are the same programs as before.

`READJAX_DEVICES=1` (or N) uses only the first N local devices of one process (e.g. to compare
against one). Simulated CPU devices for tests: `XLA_FLAGS=--xla_force_host_platform_device_count=8`,
set before jax is imported.

Several processes (hosts) run the same command; `initialize` starts `jax.distributed` from the flags
`--coordinator HOST:PORT --num-processes N --process-id I` or JAX's environment (`$JAX_COORDINATOR_ADDRESS`;
N and I from Slurm's srun or Open MPI's mpirun when not given). Every process then computes the same
host values (keys, start states, the dataset) and `replicate` / `shard_leading` build global arrays
from them (`jax.device_put` takes only this process's devices); `over_rows` gathers each episode's
result to every process, so the host code after a rollout is the same in every process.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from readjax.errors import UserError

AXIS = "data"
# The world size of the launchers whose processes JAX's cluster detection (jax._src.clusters) reads
# the rest from: Slurm's srun, Open MPI's mpirun.
LAUNCHER_SIZES = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")


def requested(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
              environ=None) -> bool:
    """Whether the command is one of several processes: a flag given (other than --num-processes 1),
    $JAX_COORDINATOR_ADDRESS set, or a launcher's world size above 1."""
    environ = os.environ if environ is None else environ
    if num_processes == 1:
        return False
    if coordinator is not None or num_processes is not None or process_id is not None:
        return True
    if environ.get("JAX_COORDINATOR_ADDRESS", "").strip():
        return True
    return any(environ.get(k, "").strip().isdigit() and int(environ[k]) > 1 for k in LAUNCHER_SIZES)


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               environ=None) -> int:
    """Join the processes of one run into one JAX system (`jax.distributed.initialize`) when
    `requested`; the number of processes. Call it before any JAX computation: the backend is
    created with the other processes' devices (CPU collectives: gloo, JAX's default)."""
    if not requested(coordinator, num_processes, process_id, environ):
        return 1
    if not jax.distributed.is_initialized():
        try:
            jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                       process_id=process_id)
        except (ValueError, TypeError) as e:
            raise UserError(f"cannot start the processes' JAX system ({e}): pass --coordinator HOST:PORT "
                            f"--num-processes N --process-id I to every process, or launch them with srun / "
                            f"mpirun") from None
    # One collective while the processes are in step (they have just met): XLA's CPU collectives
    # (gloo) connect the processes at the first one and give up when one arrives 30 s after another,
    # as a process still compiling the first sharded program may; later ones wait as long as needed.
    from jax.experimental import multihost_utils
    multihost_utils.process_allgather(np.int32(jax.process_index()))
    return jax.process_count()


def is_main() -> bool:
    """Process 0: the one that writes files, metrics and wandb (every process computes)."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Every process waits here for the others (nothing with one process): e.g. until process 0 has
    written a file the others read."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


def agree(flag: bool) -> bool:
    """Process 0's `flag` on every process (itself with one process): a decision that must be the
    same everywhere, e.g. whether this chunk saves a (collective) checkpoint by process 0's clock."""
    if jax.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils
    return bool(multihost_utils.broadcast_one_to_all(np.asarray(bool(flag))))


@functools.lru_cache(maxsize=None)
def _mesh(n: int) -> Mesh | None:
    devices = jax.local_devices()[:n]
    return Mesh(np.array(devices), (AXIS,)) if len(devices) > 1 else None


@functools.lru_cache(maxsize=None)
def _global_mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), (AXIS,))


def mesh() -> Mesh | None:
    """The mesh over every process's devices (several processes), else over the local devices (the
    first $READJAX_DEVICES of them); None for one device."""
    if jax.process_count() > 1:
        return _global_mesh()
    n = os.environ.get("READJAX_DEVICES", "").strip()
    return _mesh(int(n) if n else len(jax.local_devices()))


def size(m: Mesh | None = None) -> int:
    m = mesh() if m is None else m
    return 1 if m is None else m.devices.size


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _global(x, s: NamedSharding):
    """A global array of sharding `s` (spanning processes) from this process's copy of `x` (every
    process holds the same values)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return jax.device_put(x, s)           # already global (e.g. restored by orbax): resharded
    if hasattr(x, "dtype") and _is_key(x):
        return jax.random.wrap_key_data(_global(jax.random.key_data(x), s), impl=jax.random.key_impl(x))
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, s, lambda idx: host[idx])


def _put(tree, s: NamedSharding):
    if jax.process_count() == 1:
        return jax.device_put(tree, s)
    return jax.tree.map(lambda x: _global(x, s), tree)


def gather(tree):
    """Every process's copy of the global arrays in `tree` (sharded over processes), as numpy."""
    from jax.experimental import multihost_utils

    def one(x):
        if _is_key(x):
            return jax.random.wrap_key_data(one(jax.random.key_data(x)), impl=jax.random.key_impl(x))
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return jax.tree.map(one, tree)


def replicate(tree, m: Mesh | None = None):
    """`tree` on every device of the mesh (unchanged without one)."""
    m = mesh() if m is None else m
    if m is None:
        return tree
    return _put(tree, NamedSharding(m, P()))


def shard_leading(tree, m: Mesh | None = None):
    """`tree`'s leading axis split over the mesh (its length must be a multiple of the devices)."""
    m = mesh() if m is None else m
    if m is None:
        return tree
    return _put(tree, NamedSharding(m, P(AXIS)))


def pad_rows(tree, multiple: int):
    """(tree with its leading axis padded to a multiple of `multiple` by repeating the last row, n)."""
    n = jax.tree.leaves(tree)[0].shape[0]
    pad = -n % multiple
    if pad == 0:
        return tree, n
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], 0), tree), n


def over_rows(fn):
    """fn(tree) -> tree with the leading axis of every leaf being independent rows (episodes):
    the rows are padded to a multiple of the devices, split over them, and the result is cut back
    (with several processes, gathered to every process first). Each row's result is its own, so it
    is the one-device result (to the backend's arithmetic)."""
    def run(tree):
        m = mesh()
        if m is None or any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree)):
            return fn(tree)       # one device, or traced inside an outer jit (which places it)
        padded, n = pad_rows(tree, size(m))
        out = fn(shard_leading(padded, m))
        if jax.process_count() > 1:
            out = gather(out)
        return jax.tree.map(lambda x: x[:n], out)
    return run


def constrain_rows(x, m: Mesh | None):
    """Inside jit: `x`'s leading axis (a batch) split over `m` where it divides evenly."""
    if m is None or x.shape[0] % size(m):
        return x
    return jax.lax.with_sharding_constraint(x, NamedSharding(m, P(AXIS)))
