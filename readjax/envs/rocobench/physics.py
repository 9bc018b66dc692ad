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
    """The scene on MJX: `run` is pure and jittable, vmap it for batches.

    The scene's welds (one per robot and object, `eq_seq`'s columns) are merged per object in the
    MJX model: an object is held by one robot at a time, and MJX gives every weld its 6 constraint
    rows, active or not. The merged weld of an object joins the world body to it, its target (the
    weld's relative position) set every substep to where the active weld's robot holds it: the same
    constraint rows as the robot's own weld (a mocap body has no degrees of freedom and the robots'
    mocaps are never turned), so C MuJoCo's scene (`HostPhysics`) keeps the welds per robot. Two
    welds of one object active at once would pull it to the mean of their targets; the tasks'
    rules never switch on two."""

    def __init__(self, model: mujoco.MjModel):
        self.merge = weld_merge(model)
        self.model = mjx.put_model(model)
        if self.merge is not None:
            keep = self.merge["keep"]
            self.model = self.model.replace(
                neq=len(keep), eq_type=self.model.eq_type[keep], eq_obj1id=np.zeros(len(keep), self.model.eq_obj1id.dtype),
                eq_obj2id=self.model.eq_obj2id[keep], eq_objtype=self.model.eq_objtype[keep],
                eq_active0=self.model.eq_active0[keep], eq_solref=self.model.eq_solref[keep],
                eq_solimp=self.model.eq_solimp[keep], eq_data=self.model.eq_data[keep])
        self.data = mjx.make_data(self.model)
        # One jitted function per scene: a program that steps it (a rollout, a check, a queue) calls
        # it nested, and JAX traces and batches its substeps once per shape for all of them.
        self.run = jax.jit(self.substeps)

    def substeps(self, qpos, qvel, mocap_seq, eq_seq):
        """`run`'s body: the schedule's substeps from (qpos, qvel), (final qpos, final qvel)."""
        m = self.model
        d = self.data.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap_seq[0])

        def substep(d, x):
            mp, eq = x
            if self.merge is None:
                return mjx.step(m, d.replace(mocap_pos=mp, eq_active=eq)), None
            active, target = merged_welds(self.merge, mp, eq)
            m_t = m.replace(eq_data=m.eq_data.at[:, 3:6].set(target))
            return mjx.step(m_t, d.replace(mocap_pos=mp, eq_active=active)), None

        d, _ = jax.lax.scan(substep, d, (mocap_seq, eq_seq))
        return d.qpos, d.qvel


def weld_merge(model: mujoco.MjModel):
    """The tables `merged_welds` needs (numpy), or None where some weld is not a mocap robot's
    weld to an object with the same solver parameters (then MJX keeps every weld)."""
    if model.neq == 0:
        return None
    body1, body2 = model.eq_obj1id, model.eq_obj2id
    robot = model.body_mocapid[body1]
    uniform = (model.eq_solref == model.eq_solref[0]).all() and (model.eq_solimp == model.eq_solimp[0]).all()
    plain = (model.eq_type == mujoco.mjtEq.mjEQ_WELD).all() and (model.eq_objtype == mujoco.mjtObj.mjOBJ_BODY).all()
    unturned = np.allclose(model.body_quat[body1], [1, 0, 0, 0]) and np.allclose(model.eq_data[:, 6:10], [1, 0, 0, 0])
    if not (uniform and plain and unturned and (robot >= 0).all() and (model.body_mocapid[body2] < 0).all()):
        return None
    objects, keep, slot = np.unique(body2, return_index=True, return_inverse=True)
    return dict(keep=keep, robot=robot, onehot=(slot[:, None] == np.arange(len(objects))[None]).astype(np.float32),
                offset=np.asarray(model.eq_data[:, 3:6], np.float32))


def merged_welds(merge, mocap, eq):
    """(active (n_objects,), target (n_objects, 3)) of the merged welds for the scene's weld states
    `eq` (n_welds,) and the robots' mocap positions (n_robots, 3)."""
    on = eq.astype(jnp.float32)[:, None] * merge["onehot"]                        # (n_welds, n_objects)
    count = on.sum(0)
    where = mocap[merge["robot"]] + merge["offset"]                              # (n_welds, 3)
    target = (on.T @ where) / jnp.maximum(count, 1.0)[:, None]
    return count > 0, target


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
