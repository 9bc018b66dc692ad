"""Collision checks of arm configurations in an `ArmScene`: which named pairs
(agents, objects, the table) touch when every arm is at a given configuration, on the host
(C MuJoCo: `mj_kinematics` + `mj_collision`, `data.contact`) and batched on MJX
(`mjx.kinematics` + `mjx.collision`, vmapped, jitted with `ik.compiler_options()`).

Names. Every collision geom belongs to a *label*: an agent (all geoms of its arm, mount to
gripper), an object (its body's geoms) or ``table``. A check returns an (L, L) boolean matrix over
the labels ``agents + objects + ("table",)``; `pair_names` turns it into RoCo's pair names
("Alice-Bob", "Alice-blue_square", "Bob-Bob" for a self-collision, "Chad-table").

What counts (the allowed-pair rules, see docs/arms-motion.md):
- a contact counts when its penetration exceeds `tol` (1 mm) and it involves an arm or a held
  object; contacts among resting objects and between resting objects and the table never count
  (they are the scene lying still);
- a held object (per agent, `Holding`) is placed kinematically at its grasp pose relative to the
  agent's grasp site; it may touch its own gripper (always allowed) and the table (it is put down
  on it, and Sweep's broom drags cubes along it);
- `allowed` (an (L, L) matrix, e.g. `allow(space, [("Alice", "blue_square")])`) adds pairs the
  caller permits: the object an agent is about to grasp, a tool and its target, what a held
  food is put on;
- arm-table: the arms do not collide with the table plane in MuJoCo (it is infinite for
  collisions while the bases stand beside it, below its top), so the rule is geometric: an arm
  collision geom whose lowest point lies over the table top (|x| <= 1.6, |y| <= 0.4 m, RoCo's
  table) and more than `table_tol` (5 mm) below it is a collision with ``table``. The bases and
  shoulders stand outside the top's footprint and never trigger it.
- self-collisions (an arm's links within two joints of each other are excluded in the model)
  count as ``Agent-Agent``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from readjax.envs.rocobench.arms import ik
from readjax.envs.rocobench.arms import scene as arm_scene_mod
from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()
from mujoco import mjx  # noqa: E402

TOL = 1e-3            # m of penetration before a contact counts
TABLE_TOL = 5e-3      # m an arm geom may dip below the table top (over the table) before it counts


# ---------------------------------------------------------------- quaternions (w, x, y, z), numpy or jax
def quat_mul(a, b, xp=jnp):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_conj(q, xp=jnp):
    return q * xp.asarray([1.0, -1.0, -1.0, -1.0])


def relative_pose(site_pos, site_R, obj_pos, obj_quat, xp=np):
    """The object's pose in the site frame: (7,) position then quaternion (numpy in float64, or jax)."""
    arr = (lambda x: np.asarray(x, float)) if xp is np else xp.asarray
    site_q = ik.mat_to_quat(arr(site_R), xp)
    rel_p = arr(site_R).T @ (arr(obj_pos) - arr(site_pos))
    rel_q = quat_mul(quat_conj(site_q, xp), arr(obj_quat), xp)
    return xp.concatenate([rel_p, rel_q / xp.linalg.norm(rel_q)])


def apply_pose(site_pos, site_R, rel, xp=jnp):
    """World (7,) pose of a held object from the site pose and its relative pose."""
    q = quat_mul(ik.mat_to_quat(site_R, xp), rel[3:], xp)
    return xp.concatenate([site_pos + site_R @ rel[:3], q / xp.linalg.norm(q)])


@dataclasses.dataclass(frozen=True)
class Holding:
    """What each agent holds: `held[i]` an object index or -1, `rel[i]` its (7,) pose in the
    agent's grasp-site frame (see `relative_pose`)."""
    held: np.ndarray     # (n_agents,) int
    rel: np.ndarray      # (n_agents, 7)

    @staticmethod
    def none(n_agents: int) -> "Holding":
        rel = np.zeros((n_agents, 7))
        rel[:, 3] = 1.0
        return Holding(np.full(n_agents, -1, np.int32), rel)


class CollisionSpace:
    """Static facts of a scene for the checkers: labels, each geom's label, the arms' qpos
    addresses (agent order, slide first: the layout of an `arm configuration` vector `q`), sites
    and the arm geoms the table rule looks at."""

    def __init__(self, sc: arm_scene_mod.ArmScene):
        m = sc.model
        self.scene, self.model = sc, m
        self.agents = tuple(a.agent for a in sc.arms)
        n_obj = int(min(a.qpos_adr[0] for a in sc.arms)) // 7
        self.objects = tuple(m.body(m.jnt_bodyid[j]).name for j in range(m.njnt)
                             if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE)[:n_obj]
        self.n_obj = n_obj
        self.labels = self.agents + self.objects + ("table",)
        self.L = len(self.labels)
        self.table = self.L - 1
        obj_body = {m.body(o).id: len(self.agents) + k for k, o in enumerate(self.objects)}
        label = np.full(m.ngeom, self.L, np.int32)           # L = "no label" (never counts)
        for g in range(m.ngeom):
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue
            b = int(m.geom_bodyid[g])
            name = m.body(b).name
            for i, a in enumerate(sc.arms):
                if name.startswith(a.prefix):
                    label[g] = i
            if b in obj_body:
                label[g] = obj_body[b]
            if m.geom(g).name == "table":
                label[g] = self.table
        self.geom_label = label
        self.arm_qadr = np.concatenate([np.asarray(a.qpos_adr) for a in sc.arms])
        self.arm_slices = []
        k = 0
        for a in sc.arms:
            self.arm_slices.append(slice(k, k + a.n_joints))
            k += a.n_joints
        self.nq_arms = k
        self.sites = np.array([m.site(a.site).id for a in sc.arms])
        self.lo = np.concatenate([[m.jnt_range[m.joint(j).id][0] for j in a.joints] for a in sc.arms])
        self.hi = np.concatenate([[m.jnt_range[m.joint(j).id][1] for j in a.joints] for a in sc.arms])
        self.home = np.concatenate([np.asarray(a.home, float) for a in sc.arms])
        # Arm geoms for the table rule: type, size, label.
        ag = [g for g in range(m.ngeom) if label[g] < len(self.agents)]
        self.arm_geoms = np.array(ag, np.int32)
        self.arm_geom_type = np.array([int(m.geom_type[g]) for g in ag], np.int32)
        self.arm_geom_size = np.array([m.geom_size[g] for g in ag], float)
        self.arm_geom_label = label[ag]
        self.is_arm = np.arange(self.L) < len(self.agents)
        self.is_obj = (np.arange(self.L) >= len(self.agents)) & (np.arange(self.L) < self.table)
        self.table_half = arm_scene_mod.TABLE_HALF

    def label_index(self, name: str) -> int:
        return self.labels.index(name)

    def obj_index(self, name: str) -> int:
        return self.objects.index(name)

    def qpos(self, q, obj_qpos):
        """Full scene qpos from an arm configuration vector and the objects' qpos (numpy)."""
        full = self.model.qpos0.copy()
        full[:7 * self.n_obj] = np.asarray(obj_qpos, float)[:7 * self.n_obj]
        full[self.arm_qadr] = q
        return full

    def pair_names(self, mat) -> list[str]:
        """Names of the colliding pairs of an (L, L) matrix ("Alice-Bob", agents first)."""
        mat = np.asarray(mat)
        out = []
        for i in range(self.L):
            for j in range(i, self.L):
                if mat[i, j] or mat[j, i]:
                    out.append(f"{self.labels[i]}-{self.labels[j]}")
        return out


def allow(space: CollisionSpace, pairs) -> np.ndarray:
    """(L, L) matrix of allowed pairs from (name, name) tuples."""
    a = np.zeros((space.L, space.L), bool)
    for x, y in pairs:
        i, j = space.label_index(x), space.label_index(y)
        a[i, j] = a[j, i] = True
    return a


def _relevance(space: CollisionSpace, held, allowed, xp):
    """Which label pairs count: involving an arm or a held object, minus the allowed pairs, a
    held object with its own holder and a held object with the table."""
    L, n_ag = space.L, len(space.agents)
    held = xp.asarray(held)
    is_held = xp.zeros(L, bool)
    own = xp.zeros((L, L), bool)
    for i in range(n_ag):
        k = xp.where(held[i] >= 0, n_ag + held[i], L)     # L: out of range, dropped
        if xp is np:
            if held[i] >= 0:
                is_held[n_ag + held[i]] = True
                own[i, n_ag + held[i]] = own[n_ag + held[i], i] = True
        else:
            is_held = is_held.at[k].set(True, mode="drop")
            own = own.at[i, k].set(True, mode="drop").at[k, i].set(True, mode="drop")
    act = xp.asarray(space.is_arm) | is_held
    rel = act[:, None] | act[None, :]
    tab = xp.zeros((L, L), bool)
    if xp is np:
        tab[space.table, :] = is_held
        tab[:, space.table] = is_held
    else:
        tab = tab.at[space.table, :].set(is_held).at[:, space.table].set(is_held)
    return rel & ~xp.asarray(allowed) & ~own & ~tab


def _table_hits(space: CollisionSpace, xpos, xmat, xp):
    """(n_agents,) bool: some arm geom dips below the table top over the table (geom poses in)."""
    g = space.arm_geoms
    c = xpos[g]                                # (G, 3)
    R = xmat[g].reshape(-1, 3, 3)
    size = xp.asarray(space.arm_geom_size)
    t = xp.asarray(space.arm_geom_type)
    # capsule: endpoints along the local z axis at +-half length; sphere: the centre; box: centre xy
    half = size[:, 1]
    ends = xp.stack([c + R[:, :, 2] * half[:, None], c - R[:, :, 2] * half[:, None]], 1)   # (G, 2, 3)
    low_end = xp.argmin(ends[..., 2], 1)
    cap_pt = xp.take_along_axis(ends, low_end[:, None, None], 1)[:, 0]
    cap_low = cap_pt[:, 2] - size[:, 0]
    box_low = c[:, 2] - (xp.abs(R[:, 2, :]) * size).sum(-1)
    sph_low = c[:, 2] - size[:, 0]
    CAP, BOX = int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX)
    low = xp.where(t == CAP, cap_low, xp.where(t == BOX, box_low, sph_low))
    pt = xp.where((t == CAP)[:, None], cap_pt, c)
    over = (xp.abs(pt[:, 0]) <= space.table_half[0]) & (xp.abs(pt[:, 1]) <= space.table_half[1])
    hit = over & (low < -TABLE_TOL)
    lab = xp.asarray(space.arm_geom_label)
    return xp.stack([xp.any(hit & (lab == i)) for i in range(len(space.agents))])


# ---------------------------------------------------------------- host: C MuJoCo
class HostChecker:
    """Collision checks in C MuJoCo, one configuration at a time (float64)."""

    def __init__(self, space: CollisionSpace, tol: float = TOL):
        self.space, self.tol = space, tol
        self.model = space.model
        self.data = mujoco.MjData(self.model)

    def place(self, q, obj_qpos, holding: Holding):
        """Kinematics with every arm at q and each held object at its grasp pose; returns data."""
        sp, m, d = self.space, self.model, self.data
        d.qpos[:] = sp.qpos(q, obj_qpos)
        mujoco.mj_kinematics(m, d)
        if (holding.held >= 0).any():
            for i, k in enumerate(holding.held):
                if k >= 0:
                    R = d.site_xmat[sp.sites[i]].reshape(3, 3)
                    d.qpos[7 * k:7 * k + 7] = apply_pose(d.site_xpos[sp.sites[i]].copy(), R.copy(), holding.rel[i], np)
            mujoco.mj_kinematics(m, d)
        return d

    def check(self, q, obj_qpos, holding: Holding, allowed=None):
        """(L, L) bool matrix of the pairs that count (see the module docstring)."""
        sp, m = self.space, self.model
        d = self.place(q, obj_qpos, holding)
        mujoco.mj_collision(m, d)
        L = sp.L
        mat = np.zeros((L + 1, L + 1), bool)
        if d.ncon:
            dist = d.contact.dist[:d.ncon]
            g = d.contact.geom[:d.ncon]
            pen = dist < -self.tol
            la, lb = sp.geom_label[g[pen, 0]], sp.geom_label[g[pen, 1]]
            mat[la, lb] = True
            mat[lb, la] = True
        mat = mat[:L, :L]
        hits = _table_hits(sp, d.geom_xpos, d.geom_xmat, np)
        mat[:len(sp.agents), sp.table] |= hits
        mat[sp.table, :len(sp.agents)] |= hits
        allowed = np.zeros((L, L), bool) if allowed is None else allowed
        return mat & _relevance(sp, holding.held, allowed, np)

    def check_batch(self, Q, obj_qpos, holding: Holding, allowed=None) -> np.ndarray:
        return np.stack([self.check(q, obj_qpos, holding, allowed) for q in np.asarray(Q, float)])

    def contacts(self, q, obj_qpos, holding: Holding, allowed=None):
        """The counting contacts at q by geom: [(geom1 name, geom2 name, dist)] (for diagnosis;
        table-rule hits appear as (agent, "table", nan))."""
        sp, m = self.space, self.model
        M = self.check(q, obj_qpos, holding, allowed)
        d = self.data
        out = []
        for c in d.contact[:d.ncon]:
            la, lb = sp.geom_label[c.geom[0]], sp.geom_label[c.geom[1]]
            if c.dist < -self.tol and la < sp.L and lb < sp.L and M[la, lb]:
                out.append((m.geom(c.geom[0]).name, m.geom(c.geom[1]).name, float(c.dist)))
        for i, a in enumerate(sp.agents):
            if M[i, sp.table]:
                out.append((a, "table", float("nan")))
        return out

    def site_poses(self, q, obj_qpos=None):
        """(n_agents, 3) site positions and (n_agents, 3, 3) rotations at q."""
        sp = self.space
        d = self.place(q, np.zeros(7 * sp.n_obj) if obj_qpos is None else obj_qpos, Holding.none(len(sp.agents)))
        return d.site_xpos[sp.sites].copy(), d.site_xmat[sp.sites].reshape(-1, 3, 3).copy()


# ---------------------------------------------------------------- MJX: jit + vmap
class MjxChecker:
    """The same check on MJX, batched: `check_batch(Q (B, nq_arms), obj_qpos, holding, allowed)`.
    Batches are padded to a multiple of `chunk` so one compiled function serves every size."""

    def __init__(self, space: CollisionSpace, tol: float = TOL, chunk: int = 64):
        self.space, self.tol, self.chunk = space, tol, chunk
        self.model = mjx.put_model(space.model)
        self.data = mjx.make_data(self.model)
        self.qpos0 = jnp.asarray(space.model.qpos0, jnp.float32)
        self.geom_label = jnp.asarray(space.geom_label)

    def one(self, q, obj_qpos, held, rel, allowed):
        sp, m = self.space, self.model
        qpos = self.qpos0.at[:7 * sp.n_obj].set(obj_qpos[:7 * sp.n_obj]).at[sp.arm_qadr].set(q)
        d = mjx.kinematics(m, self.data.replace(qpos=qpos))
        for i in range(len(sp.agents)):
            k = held[i]
            pose = apply_pose(d.site_xpos[sp.sites[i]], d.site_xmat[sp.sites[i]].reshape(3, 3), rel[i], jnp)
            cur = jax.lax.dynamic_slice(qpos, (7 * jnp.maximum(k, 0),), (7,))
            qpos = jax.lax.dynamic_update_slice(qpos, jnp.where(k >= 0, pose, cur), (7 * jnp.maximum(k, 0),))
        d = mjx.kinematics(m, d.replace(qpos=qpos))
        d = mjx.collision(m, d)
        c = d._impl.contact
        L = sp.L
        pen = c.dist < -self.tol
        la, lb = self.geom_label[c.geom1], self.geom_label[c.geom2]
        mat = jnp.zeros((L + 1, L + 1), bool).at[la, lb].max(pen).at[lb, la].max(pen)[:L, :L]
        hits = _table_hits(sp, d.geom_xpos, d.geom_xmat, jnp)
        n = len(sp.agents)
        mat = mat.at[:n, sp.table].max(hits).at[sp.table, :n].max(hits)
        return mat & _relevance(sp, held, allowed, jnp)

    @functools.cached_property
    def _batch(self):
        return ik.jit(jax.vmap(self.one, in_axes=(0, None, None, None, None)))

    def check_batch(self, Q, obj_qpos, holding: Holding, allowed=None) -> np.ndarray:
        sp = self.space
        Q = np.asarray(Q, np.float32)
        B = Q.shape[0]
        pad = (-B) % self.chunk
        if pad:
            Q = np.concatenate([Q, np.repeat(Q[-1:], pad, 0)])
        allowed = np.zeros((sp.L, sp.L), bool) if allowed is None else allowed
        obj = jnp.asarray(np.asarray(obj_qpos, np.float32))
        held, rel = jnp.asarray(holding.held, jnp.int32), jnp.asarray(holding.rel, jnp.float32)
        out = [np.asarray(self._batch(jnp.asarray(Q[s:s + self.chunk]), obj, held, rel, jnp.asarray(allowed)))
               for s in range(0, Q.shape[0], self.chunk)]
        return np.concatenate(out)[:B]

    def check(self, q, obj_qpos, holding: Holding, allowed=None):
        return self.check_batch(np.asarray(q)[None], obj_qpos, holding, allowed)[0]
