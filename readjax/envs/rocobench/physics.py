"""High-level actions as scripted end-effector motions, executed as MuJoCo physics substeps.

A joint action becomes a `Motion`: for each robot a pick point and a place point, and which weld
constraints switch on or off between the phases of one action:

    approach (APPROACH substeps): every robot moves from where it is to its pick point;
    carry (CARRY substeps):       `grasp` welds switch on, robots move along an arc to the place point;
    hold (HOLD substeps):         robots stay still until what they carry has caught up (a weld is a
                                  soft constraint: at 0.01 s substeps it trails a fast motion);
    drop (DROP substeps):         `release` welds switch off, `attach` welds switch on, and released
                                  objects fall and settle under gravity and contact.

`schedule` turns a Motion into per-substep mocap targets and weld states. The same schedule
drives MJX (`mjx_run`: jittable, vmappable, `lax.scan` over substeps) and C MuJoCo
(`HostPhysics.run`: one environment on the host), so both simulate the same motion.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()
from mujoco import mjx  # noqa: E402

APPROACH, CARRY, HOLD, DROP = 8, 16, 10, 8
SUBSTEPS = APPROACH + CARRY + HOLD + DROP


@struct.dataclass
class Motion:
    pick: jax.Array      # (n_robots, 3) end of the approach
    place: jax.Array     # (n_robots, 3) end of the carry
    lift: jax.Array      # (n_robots,) arc height of the carry (m)
    grasp: jax.Array     # (n_eq,) bool, on from the carry
    release: jax.Array   # (n_eq,) bool, off at the drop
    attach: jax.Array    # (n_eq,) bool, on at the drop


def schedule(motion: Motion, mocap0: jax.Array, eq0: jax.Array):
    """Per-substep mocap positions (SUBSTEPS, n_robots, 3) and weld states (SUBSTEPS, n_eq)."""
    # Smoothstep timing: robots (and what they carry) start and stop at rest, so a released
    # object falls straight down instead of flying on.
    ease = lambda u: u * u * (3.0 - 2.0 * u)
    u1 = ease((jnp.arange(APPROACH) + 1.0) / APPROACH)
    u2 = ease((jnp.arange(CARRY) + 1.0) / CARRY)
    lerp = lambda a, b, u: a[None] + (b - a)[None] * u[:, None, None]
    arc = lambda h, u: jnp.sin(jnp.pi * u)[:, None] * h[None, :]
    p1 = lerp(mocap0, motion.pick, u1)
    p1 = p1.at[..., 2].add(arc(jnp.full_like(motion.lift, 0.04), u1))
    p2 = lerp(motion.pick, motion.place, u2)
    p2 = p2.at[..., 2].add(arc(motion.lift, u2))
    p3 = jnp.broadcast_to(motion.place, (HOLD + DROP,) + motion.place.shape)
    mocap = jnp.concatenate([p1, p2, p3])
    carry = eq0 | motion.grasp
    settle = (carry & ~motion.release) | motion.attach
    eq = jnp.concatenate([jnp.broadcast_to(eq0, (APPROACH,) + eq0.shape),
                          jnp.broadcast_to(carry, (CARRY + HOLD,) + eq0.shape),
                          jnp.broadcast_to(settle, (DROP,) + eq0.shape)])
    return mocap, eq


class MjxPhysics:
    """The scene on MJX: `run` is pure and jittable, vmap it for batches."""

    def __init__(self, model: mujoco.MjModel):
        self.model = mjx.put_model(model)
        self.data = mjx.make_data(self.model)

    def run(self, qpos, qvel, mocap_seq, eq_seq):
        m = self.model
        d = self.data.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap_seq[0], eq_active=eq_seq[0])

        def substep(d, x):
            mp, eq = x
            d = d.replace(mocap_pos=mp, eq_active=eq)
            return mjx.step(m, d), None

        d, _ = jax.lax.scan(substep, d, (mocap_seq, eq_seq))
        return d.qpos, d.qvel


class HostPhysics:
    """The same scene in C MuJoCo for one environment on the host (faster than MJX at batch 1 on a CPU)."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)

    def run(self, qpos, qvel, mocap_seq, eq_seq, on_substep=None):
        """`on_substep(i, data)` (optional) sees the simulation after every substep, e.g. to render."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = np.asarray(qpos)
        d.qvel[:] = np.asarray(qvel)
        mocap_seq, eq_seq = np.asarray(mocap_seq), np.asarray(eq_seq)
        for i, (mp, eq) in enumerate(zip(mocap_seq, eq_seq)):
            d.mocap_pos[:] = mp
            d.eq_active[:] = eq
            mujoco.mj_step(m, d)
            if on_substep is not None:
                on_substep(i, d)
        return d.qpos.astype(np.float32).copy(), d.qvel.astype(np.float32).copy()
