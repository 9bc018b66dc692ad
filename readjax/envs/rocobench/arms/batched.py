"""The arms' verification of one joint action as a pure JAX function (the GPU path): jit- and
vmap-able, so that a task made with `arms=True` steps under jit in batches
(`armed.ArmedTask.step`). `BatchedArmPlanner.plan(state, joint_action, key)` mirrors the host's
`ArmVerifier.plans` + `MotionPlanner.plan` with fixed shapes:

- per agent up to `N_SLOTS` plans, in the host's order (to the grasp point and grasp; to the place
  point, carrying; DUMP's turn of the tool; back to the rest pose), the absent ones compacted away
  as the host's list has none, each up to `N_WAY` of RoCo's waypoints (pose and a valid mask);
- reach: `ik.Reach.ok` of every valid waypoint; as the host, the first joint plan with a point out
  of reach names every agent out of reach in it (each one's first point, its target first);
- IK: one `lax.scan` over the waypoint slots, every agent at once, each seeded by its previous
  solution; the restarts of `MjxIK.starts` (the seed first) vmapped, `MjxIK`'s DLS for all arms in
  one MJX kinematics of the arm scene, and the host's choice per agent (the seeded run when it
  succeeds, else `ik.select_restart`), passed over, as the host's and RoCo's IK do, when the waypoint's
  joint configuration collides (the nearest successful restart whose configuration is free, if
  any), each plan checked with what is held and where the objects are during it;
- collision: the joint path of all arms, straight in joint space between consecutive waypoint
  configurations, `samples` configurations a segment, `MjxChecker.one`, with the held objects
  grasped and released between the plans as the host does; the first `via_segments` colliding
  segments each try `n_vias` random via-configurations (`via_search`'s draw), straight and via
  configurations through one compiled check;
- memory: an env checks `chunk` configurations at a time (the path's and the IK retry's), each
  check being most of what XLA allocates per env (docs/measurements/2026-12-22-arm-planner-memory.md).

Departures from the host, measured in docs/arms-jitted-planner.md: float32 MJX kinematics
and collisions; its own random restarts and vias (from `key`); at most `via_segments` rescued
segments per joint action (the host tries every colliding one) and `n_vias` = 16 by default (host
64); the IK collision retry over the 12 restarts only (the host draws 8 more when all collide);
every slot solved and every configuration checked, masked at the end, except what an env does
not need (`cond_some`: a waypoint slot it has no agent in, a chunk of segments none of which
moves, the vias when nothing collides, the 12 restarts and their checks when every agent's
seeded run succeeds and is free), run for the envs that need it `share` of the batch at a time (with `share=None`,
`cond_any`: for the whole batch as soon as one env needs it); the host stops at the first failure
and restarts IK only when the seed fails. Rule failures and all-WAIT plan nothing (codes 0; the
rules' codes come from `env.check`, as on the host), so their lanes solve and check nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.rocobench import codes
from readjax.envs.rocobench.arms import collision, ik, motion
from readjax.envs.rocobench.arms.verify import LEVEL, ArmVerifier
from readjax.envs.rocobench.mujoco_setup import import_mujoco

if TYPE_CHECKING:
    from readjax.envs.rocobench.arms.task import TabletopTask

import_mujoco()
from mujoco import mjx  # noqa: E402

N_SLOTS = 4                                  # an agent's plans: grasp, carry, DUMP's turn, rest
N_WAY = motion.N_INTERP + 4                  # lift, interpolated points, over the target, hover, target
IDENTITY = jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
CODES = jnp.array([codes.OK, codes.ARM_OUT_OF_REACH, codes.ARM_IK_FAILED, codes.ARM_COLLISION], jnp.int32)


@struct.dataclass
class ArmMotion:
    """The outcome of planning one joint action (fixed shapes; batched under vmap)."""
    codes: jax.Array        # (n_agents,) codes.ARM_* per agent, 0 where the motion plans or nothing is planned
    code: jax.Array         # () motion.OK / OUT_OF_REACH / IK_FAILED / COLLISION
    agent: jax.Array        # () the failing agent of a reach (the first out of reach) / IK failure, else -1
    plan: jax.Array         # () the failing joint plan, else -1
    xyz: jax.Array          # (3,) the failing target of a reach / IK failure
    unreachable: jax.Array  # (n_agents,) bool: every agent out of reach in the failing plan (reach)
    unreachable_xyz: jax.Array  # (n_agents, 3) each one's first point out of reach
    pairs: jax.Array        # (L, L) bool: the colliding label pairs of the failing segment (every sample)
    arm_q_end: jax.Array    # (nq_arms,) where the path ends (the start where nothing runs)
    vias: jax.Array         # () segments rescued by a via-configuration
    planned: jax.Array      # () bool: the rules pass and some agent acts, so the motion was planned


def slerp(q0, q1, u):
    """`motion.slerp` for a batch of fractions u (...,), branch-free."""
    dot = q0 @ q1
    q1 = jnp.where(dot < 0, -q1, q1)
    dot = jnp.abs(dot)
    near = dot > 0.9995
    th = jnp.arccos(jnp.clip(dot, -1.0, 1.0))
    u = u[..., None]
    lin = q0 + u * (q1 - q0)
    arc = (jnp.sin((1 - u) * th) * q0 + jnp.sin(u * th) * q1) / jnp.where(near, 1.0, jnp.sin(th))
    q = jnp.where(near, lin, arc)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def approach(p0, p1, quat0, quat1, hover: float, lift):
    """`motion.approach` with fixed shapes: (N_WAY, 3) points, (N_WAY, 4) orientations and the
    (N_WAY,) valid mask, the valid points first in the host's order. `lift` may be traced."""
    n = motion.N_INTERP
    hov = p1 + jnp.array([0.0, 0.0, hover])
    h = jnp.maximum(jnp.maximum(motion.LIFT_Z, p0[2]), hov[2])
    u = (jnp.arange(n) + 1.0) / (n + 1)
    xy = p0[None, :2] + (p1 - p0)[None, :2] * u[:, None]
    at_h = lambda xy: jnp.concatenate([xy, jnp.broadcast_to(h, xy.shape[:-1] + (1,))], -1)
    lifted = jnp.concatenate([at_h(p0[None, :2]), at_h(xy), at_h(p1[None, :2]), hov[None], p1[None]])
    lifted_ok = jnp.concatenate([(p0[2] < h - 1e-3)[None], jnp.ones(n + 1, bool), (hov[2] < h - 1e-3)[None],
                                 jnp.array([hover > 0])])
    straight = jnp.concatenate([p0[None] + (p1 - p0)[None] * u[:, None], jnp.broadcast_to(p1, (N_WAY - n, 3))])
    straight_ok = jnp.arange(N_WAY) < n + 1
    pts, ok = jnp.where(lift, lifted, straight), jnp.where(lift, lifted_ok, straight_ok)
    order = jnp.argsort(~ok, stable=True)
    pts, ok = pts[order], ok[order]
    quats = slerp(quat0, quat1, (jnp.arange(N_WAY) + 1.0) / ok.sum())
    return pts, quats, ok


def _replay(fn, operands):
    """fn traced once at the operands' shapes, as a function that replays its jaxpr (batching a
    jaxpr does not run the Python of MJX again)."""
    closed, shape = jax.make_jaxpr(fn, return_shape=True)(*operands)
    run, tree = jax.extend.core.jaxpr_as_fun(closed), jax.tree.structure(shape)
    return lambda *ops: jax.tree.unflatten(tree, run(*jax.tree.leaves(ops)))


def _branch(pred, true_fn, false_fn, operands, batched):
    """`lax.cond(pred, true_fn, false_fn, *operands)` whose rule under vmap is
    `batched(axis_size, lanes, v_true, v_false, ops)`: the lanes' (axis_size,) predicates, the
    vmapped branches and the operands, every one batched. Each branch is traced once."""
    fns = {}

    @jax.custom_batching.custom_vmap
    def branch(pred, *ops):
        fns.update(t=_replay(true_fn, ops), f=_replay(false_fn, ops))
        return jax.lax.cond(pred, fns["t"], fns["f"], *ops)

    @branch.def_vmap
    def rule(axis_size, in_batched, pred, *ops):
        ops = jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)), ops,
                           tuple(in_batched[1:]))
        lanes = pred if in_batched[0] else jnp.broadcast_to(pred, (axis_size,))
        out = batched(axis_size, lanes, jax.vmap(fns["t"]), jax.vmap(fns["f"]), ops)
        return out, jax.tree.map(lambda _: True, out)

    return branch(pred, *operands)


def cond_any(pred, true_fn, false_fn, *operands):
    """`lax.cond(pred, true_fn, false_fn, *operands)` that stays a branch under vmap: batched, it runs
    `true_fn` for every lane when any lane's `pred` holds (and keeps `false_fn`'s result where it
    does not), and only `false_fn` when none does, where `lax.cond` would run both for every lane
    (it becomes a select). The branches must take everything batched through `operands`; each is
    traced once."""
    def batched(axis_size, lanes, v_true, v_false, ops):
        def some(*ops):
            t, f = v_true(*ops), v_false(*ops)
            return jax.tree.map(lambda a, b: jnp.where(lanes.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), t, f)

        return jax.lax.cond(lanes.any(), some, v_false, *ops)

    return _branch(pred, true_fn, false_fn, operands, batched)


def cond_some(pred, true_fn, false_fn, *operands, share: float = 0.125):
    """`cond_any` that runs `true_fn` only for the lanes whose `pred` holds: batched, `false_fn`
    runs for every lane, then the lanes whose `pred` holds are gathered, `ceil(share * batch)` at
    a time (a `lax.while_loop` until none is left), through `true_fn`, and their results scattered
    back. A lane's result is what `lax.cond` gives it; the work is the true lanes' (rounded up to
    whole sub-batches), not the batch's as soon as one lane needs it. Unbatched, `lax.cond`."""
    def batched(axis_size, lanes, v_true, v_false, ops):
        m = max(1, min(axis_size, int(np.ceil(share * axis_size))))

        def body(carry):
            out, todo = carry
            idx = jnp.nonzero(todo, size=m, fill_value=axis_size)[0]
            got = v_true(*jax.tree.map(lambda x: x[jnp.minimum(idx, axis_size - 1)], ops))
            out = jax.tree.map(lambda o, r: o.at[idx].set(r, mode="drop"), out, got)
            return out, todo.at[idx].set(False, mode="drop")

        return jax.lax.while_loop(lambda c: c[1].any(), body, (v_false(*ops), lanes))[0]

    return _branch(pred, true_fn, false_fn, operands, batched)


def default_share() -> float | None:
    """The planner's default sub-batch: 1/8 of the batch on an accelerator (measured on one H100:
    docs/measurements/2026-12-25-arm-planner-sub-batches.md), None (`cond_any`) on the CPU, where
    the episodes step the host planner and lever 2's larger program compiles ~1.6x longer (sort1,
    batch 8) while giving the same outputs (`benchmarks/arm_shares.py`)."""
    return None if jax.default_backend() == "cpu" else 0.125


def _pair(L, a, b, on):
    """(L, L) bool with the pair (a, b) both ways where `on` (a label of -1 or beyond L drops)."""
    a = jnp.where((a < 0) | ~on, L, a)
    return jnp.zeros((L, L), bool).at[a, b].set(True, mode="drop").at[b, a].set(True, mode="drop")


class BatchedArmPlanner:
    """The jitted planner of a task with arms (see the module docstring). Built from the task's host
    verifier (`verifier`, verify.ArmVerifier: rest poses, grips, weld tables, reach regions, the collision space, the
    host IK's start draws); kinematics and collisions on MJX of the arm scene. On a CPU, jit what
    calls `plan` with `ik.jit` (XLA's fusion emitters make MJX kinematics of the arms
    exponentially slow there). `chunk`: the configurations an env checks at once; XLA's temporary
    memory grows with it by about one collision check each (0.43 MiB on the CPU)."""

    def __init__(self, env: TabletopTask, verifier: ArmVerifier, samples: int = 12, n_vias: int = 16,
                 via_segments: int = 2, via_scale=(0.3, 0.6, 1.0), chunk: int = 4, share: float | None | str = "auto"):
        v = verifier
        sp = v.space
        self.env, self.space = env, sp
        self.samples, self.n_vias, self.via_segments, self.chunk = samples, n_vias, via_segments, chunk
        self.share = default_share() if share == "auto" else share
        self.n = len(env.agents)
        self.host_ik = v.planner.ik                        # their configs, limits and start draws
        self.cfg = self.host_ik[0].cfg
        self.reach = v.planner.reach
        self.checker = collision.MjxChecker(sp)
        self.model, self.data, self.qpos0 = self.checker.model, self.checker.data, self.checker.qpos0
        m = sp.model
        self.slices = sp.arm_slices
        self.arm_qadr, self.sites = sp.arm_qadr, sp.sites
        self.site_body = m.site_bodyid[sp.sites]
        self.arm_dadr = [np.asarray(a.dof_adr) for a in v.scene.arms]
        self.lo, self.hi = jnp.asarray(sp.lo, jnp.float32), jnp.asarray(sp.hi, jnp.float32)
        self.grip = jnp.asarray(v.grip, jnp.float32)
        self.rest_pos = jnp.asarray(np.array([p for p, _ in v.rest_pose]), jnp.float32)
        self.rest_quat = jnp.asarray(np.array([q for _, q in v.rest_pose]), jnp.float32)
        self.weld_agent, self.weld_obj = jnp.asarray(v.weld_agent), jnp.asarray(v.weld_obj)
        self.weld_offset = jnp.asarray(v.weld_offset, jnp.float32)
        self.tool_weld = jnp.asarray(v.tool_weld)
        self.weld_onehot = jnp.asarray(v.weld_obj[:, None] == np.arange(sp.n_obj)[None])
        col_agent = np.concatenate([np.full(s.stop - s.start, i) for i, s in enumerate(self.slices)])
        self.col_agent = jnp.asarray(col_agent)
        slide = np.zeros(sp.nq_arms, bool)
        slide[[s.start for s in self.slices]] = True
        self.col_scale = jnp.where(jnp.asarray(slide), 1.0 / 3.0, 1.0)        # via noise: a third in m on the slides
        reps = -(-n_vias // len(via_scale))
        self.via_scales = jnp.asarray(np.repeat(np.asarray(via_scale, float), reps)[:n_vias], jnp.float32)

    def branch(self, pred, true_fn, false_fn, *operands):
        """The planner's skippable work: `cond_some` (only the lanes that need it, `share` of the
        batch at a time), or with `share=None` `cond_any` (every lane as soon as one needs it)."""
        if self.share is None:
            return cond_any(pred, true_fn, false_fn, *operands)
        return cond_some(pred, true_fn, false_fn, *operands, share=self.share)

    # ---------------------------------------------------------------- kinematics and IK
    def site_poses(self, q, jacobians: bool = False):
        """Every agent's grasp site at the arm configuration q (nq_arms,): (n, 3) positions, (n, 3, 3)
        rotations and, with `jacobians`, each agent's (6, n_i) Jacobian over its own joints (one
        MJX kinematics of the arm scene for all arms, as `MjxIK.fk` for one)."""
        d = mjx.kinematics(self.model, self.data.replace(qpos=self.qpos0.at[self.arm_qadr].set(q)))
        p, R = d.site_xpos[self.sites], d.site_xmat[self.sites].reshape(-1, 3, 3)
        if not jacobians:
            return p, R
        d = mjx.com_pos(self.model, d)
        J = []
        for i, dadr in enumerate(self.arm_dadr):
            jp, jr = mjx.jac(self.model, d, p[i], self.site_body[i])
            J.append(jnp.concatenate([jp[dadr].T, jr[dadr].T]))
        return p, R, J

    def starts(self, q, pos, key):
        """The (K, nq_arms) IK starts of every agent at one waypoint (`MjxIK.starts`: the seed first),
        within the limits."""
        cfg = self.cfg
        keys = jax.random.split(key, self.n)
        starts = jnp.concatenate([ik.start_configs(
            self.host_ik[i], jax.random.uniform(keys[i], (cfg.restarts - 1, s.stop - s.start), minval=-1.0, maxval=1.0),
            q[s], pos[i], jnp) for i, s in enumerate(self.slices)], 1)
        return jnp.clip(starts, self.lo, self.hi)

    def descend(self, q, pos, Rt):
        """One restart of every arm from q: `MjxIK.solve_from`'s DLS iterations, all arms in one
        kinematics an iteration, and `iters` + 1 passes, the last for the errors only (one
        kinematics in the program, not two). Returns q, the sites' (n, 3) positions and (n, 3, 3)
        rotations there and the (n,) position and rotation errors; only the last pass's are kept."""
        cfg = self.cfg

        def it(carry, t):
            q = carry[0]
            p, R, J = self.site_poses(q, jacobians=True)
            err = jnp.stack([jnp.concatenate([pos[i] - p[i], ik.rot_error(Rt[i], R[i])]) for i in range(self.n)])
            dq = jnp.concatenate([ik.dls_step(J[i], err[i], cfg, jnp) for i in range(self.n)])
            return (jnp.where(t < cfg.iters, jnp.clip(q + dq, self.lo, self.hi), q), p, R, err), None

        zero = 0.0 * q[0]          # zeros that depend on q: the vmapped scan's carry is batched from the start
        init = (q, jnp.zeros((self.n, 3)) + zero, jnp.zeros((self.n, 3, 3)) + zero, jnp.zeros((self.n, 6)) + zero)
        (q, p, R, err), _ = jax.lax.scan(it, init, jnp.arange(cfg.iters + 1))
        return q, p, R, jnp.linalg.norm(err[:, :3], axis=-1), jnp.linalg.norm(err[:, 3:], axis=-1)

    def restart_configs(self, Q, first, q, q_plan, valid):
        """(n, K, nq_arms): each agent's K restart configurations Q (K, nq_arms), the agents before
        it at their first choices `first`, the later ones at `q_plan` (the host's agent order)."""
        configs, row = [], q_plan
        for i, s in enumerate(self.slices):
            configs.append(jnp.broadcast_to(row, Q.shape).at[:, s].set(Q[:, s]))
            row = row.at[s].set(jnp.where(valid[i], Q[first[i], s], q[s]))
        return jnp.stack(configs)

    def free_of(self, Qs, held, rel, obj, allowed):
        """(N,) bool: the configurations Qs (N, nq_arms) free of collisions under the plan's context,
        `chunk` at a time (one traced `MjxChecker.one` under `lax.map`: what one env holds at once
        stays `chunk` checks)."""
        N = len(Qs)
        n_chunks = -(-N // self.chunk)
        Qs = jnp.concatenate([Qs, jnp.broadcast_to(Qs[-1], (n_chunks * self.chunk - N, Qs.shape[1]))])
        check = jax.vmap(self.checker.one, (0, None, None, None, None))
        hits = jax.lax.map(lambda Qc: check(Qc, obj, held, rel, allowed).any((1, 2)), Qs.reshape(n_chunks, self.chunk, -1))
        return ~hits.reshape(-1)[:N]

    def free_restarts(self, Q, first, q, q_plan, valid, ctx):
        """(n, K) bool: which of each agent's restarts (`restart_configs`) are free under `ctx`
        (held, rel, obj, allowed), every restart of every agent checked (`solve_waypoint` comes
        here only where a seeded run fails or collides)."""
        configs = self.restart_configs(Q, first, q, q_plan, valid)
        n, K = configs.shape[:2]
        return self.free_of(configs.reshape(n * K, -1), *ctx).reshape(n, K)

    def solve_waypoint(self, q, pos, quat, valid, key, q_plan=None, ctx=None):
        """`solve_restarts`, whose restarts only the host's choice needs when the seeded run fails
        or (with `ctx`) its configuration collides for some agent with a valid waypoint: the seed
        (restart 0) runs first, and `solve_restarts` only where it fails or collides (`branch`).
        Otherwise the seeded run is that choice: the same result. With `share=None` or without
        `ctx`, `solve_restarts` itself."""
        if self.share is None or ctx is None:
            return self.solve_restarts(q, pos, quat, valid, key, q_plan, ctx)
        cfg = self.cfg
        seed = self.starts(q, pos, key)[0]
        Q1, P1, R1, pe, re = self.descend(seed, pos, jax.vmap(ik.quat_to_mat)(quat))
        ok = (pe < cfg.pos_tol) & (re < cfg.rot_tol)
        zeros = [jnp.zeros((), jnp.int32)] * self.n
        free = self.free_of(self.restart_configs(Q1[None], zeros, q, q_plan, valid)[:, 0], *ctx)
        q1 = jnp.concatenate([jnp.where(valid[i], Q1[s], q[s]) for i, s in enumerate(self.slices)])
        seeded = (q1, ok | ~valid, P1, R1)
        restarts = lambda q, pos, quat, valid, key, q_plan, held, rel, obj, allowed, *_: self.solve_restarts(
            q, pos, quat, valid, key, q_plan, (held, rel, obj, allowed))
        keep = lambda *ops: tuple(ops[-4:])
        return self.branch((valid & ~(ok & free)).any(), restarts, keep, q, pos, quat, valid, key, q_plan, *ctx, *seeded)

    def solve_restarts(self, q, pos, quat, valid, key, q_plan=None, ctx=None):
        """One waypoint of every agent (pos (n, 3), quat (n, 4), valid (n,)) from the arm
        configuration q: the restarts of `starts` (the seed first) vmapped through `descend`, and
        the host's choice per agent (the seeded run if it succeeds, else `ik.select_restart` over
        all). With `ctx` (held, rel, obj, allowed of the plan) the host's collision retry
        (`MotionPlanner.solve_ik` with `collides`): a choice whose joint configuration collides (the agents before it
        at their first choices here, the later ones at `q_plan`, the plan's start, as the host's
        agent-by-agent order has them; `free_restarts`) gives way to the nearest successful
        restart whose configuration is free, if one is. (The host puts the earlier agents at their
        final choices: the two differ only when two agents retry at one waypoint; one check of
        every agent's restarts keeps one traced checker in the IK scan.) Returns q, (n,) success
        and the sites' (n, 3) positions and (n, 3, 3) rotations there; an agent without a valid
        waypoint keeps its q."""
        cfg = self.cfg
        Rt = jax.vmap(ik.quat_to_mat)(quat)
        Q, P, R, pe, re = jax.vmap(self.descend, (0, None, None))(self.starts(q, pos, key), pos, Rt)   # (K, ...)
        ok = (pe < cfg.pos_tol) & (re < cfg.rot_tol)
        pick = lambda i, good: jnp.where(good[0], 0, ik.select_restart(
            Q[:, self.slices[i]], q[self.slices[i]], pe[:, i], re[:, i], good, cfg, jnp))
        first = [pick(i, ok[:, i]) for i in range(self.n)]
        if ctx is not None:
            free = self.free_restarts(Q, first, q, q_plan, valid, ctx)
        out_q, out_ok, out_p, out_R = [], [], [], []
        for i, s in enumerate(self.slices):
            k = first[i]
            if ctx is not None:
                good = ok[:, i] & free[i]
                k = jnp.where(valid[i] & ~free[i, k] & good.any(), pick(i, good), k)
            out_q.append(jnp.where(valid[i], Q[k, s], q[s]))
            out_ok.append(ok[k, i] | ~valid[i])
            out_p.append(P[k, i])
            out_R.append(R[k, i])
        return jnp.concatenate(out_q), jnp.stack(out_ok), jnp.stack(out_p), jnp.stack(out_R)

    # ---------------------------------------------------------------- the targets
    def holding(self, state, p, R):
        """`ArmVerifier.holding`: (n,) held object per agent (-1) and (n, 7) its pose in the site
        frame, hanging at its weld offset below the grasp site (the last active weld wins, as there)."""
        active = state.eq & ~self.tool_weld
        held, rel = [], []
        for i in range(self.n):
            mine = active & (self.weld_agent == i)
            k = mine.size - 1 - jnp.argmax(mine[::-1])
            o = self.weld_obj[k]
            quat = jax.lax.dynamic_slice(state.qpos, (7 * o + 3,), (4,))
            r = collision.relative_pose(p[i], R[i], p[i] - self.grip[i] + self.weld_offset[k], quat, jnp)
            held.append(jnp.where(mine.any(), o, -1))
            rel.append(jnp.where(mine.any(), r, IDENTITY))
        return jnp.stack(held).astype(jnp.int32), jnp.stack(rel)

    def plans(self, state, a, moves, put_on, carry, held, p, R):
        """`ArmVerifier.plans` with fixed shapes, per agent (leading axis n) and plan (N_SLOTS,
        compacted): pos (n, N_SLOTS, N_WAY, 3), quat (..., 4), way (n, N_SLOTS, N_WAY) valid
        waypoints, exists (n, N_SLOTS), grasp (n, N_SLOTS) the object grasped at the plan's end or
        -1, release (n, N_SLOTS), allowed (n, N_SLOTS, L, L)."""
        sp, L, n_ag = self.space, self.space.L, self.n
        riding = ((state.eq & self.tool_weld)[:, None] & self.weld_onehot).any(0)
        obj_label = n_ag + jnp.arange(sp.n_obj)
        is_agent = jnp.arange(L) < n_ag
        ride_mask = jnp.zeros(L, bool).at[obj_label].set(riding)
        ride = (is_agent[:, None] & ride_mask[None]) | (ride_mask[:, None] & is_agent[None])   # every arm, every plan
        out = []
        for i in range(n_ag):
            acts = a[i] != codes.WAIT
            mine = self.weld_agent == i
            grasps = mine & moves.grasp & ~state.eq & ~self.tool_weld
            grasped = acts & grasps.any()
            g_obj = self.weld_obj[jnp.argmax(grasps)]
            released = acts & (mine & moves.release).any()
            pick, place = moves.pick[i] + self.grip[i], moves.place[i] + self.grip[i]
            down = self.rest_quat[i]
            start, quat0 = p[i], ik.mat_to_quat(R[i], jnp)
            carrying = jnp.where(grasped, g_obj, held[i])
            # 1. to the grasp point (RoCo's waypoints, or there already: the broom at its cube)
            way = approach(start, pick, quat0, down, motion.HOVER, True)
            there = (jnp.broadcast_to(pick, (N_WAY, 3)), jnp.broadcast_to(down, (N_WAY, 4)), jnp.arange(N_WAY) == 0)
            far = jnp.linalg.norm(pick - start) > 1e-3
            slot_g = jax.tree.map(lambda x, y: jnp.where(far, x, y), way, there)
            allowed_g = _pair(L, i, n_ag + g_obj, True) | ride
            start = jnp.where(grasped, pick, start)
            quat0 = jnp.where(grasped, down, quat0)
            ride_c = ride | (((jnp.arange(L) == n_ag + carrying) & (carrying >= 0))[:, None] & ride_mask[None])
            ride_c = ride_c | ride_c.T
            # 2. to the place point, carrying (along the table for a SWEEP)
            turn = carry[i] == codes.ARM_DUMP
            placing = acts & (jnp.linalg.norm(place - start) > 1e-3)
            lift = (jnp.linalg.norm(place[:2] - start[:2]) > LEVEL) & (carry[i] != codes.ARM_SWEEP)
            slot_c = approach(start, place, quat0, down, motion.HOVER, lift)
            allowed_c = _pair(L, n_ag + carrying, n_ag + put_on[i], (carrying >= 0) & (put_on[i] >= 0)) | ride_c
            start = jnp.where(placing, place, start)
            quat0 = jnp.where(placing, down, quat0)
            # 3. DUMP: the tool turned by DUMP_TILT about its x axis, in three steps
            c, s = np.cos(motion.DUMP_TILT / 2), np.sin(motion.DUMP_TILT / 2)
            tilted = collision.quat_mul(down, jnp.array([c, s, 0.0, 0.0]), jnp)
            u = jnp.minimum(jnp.arange(N_WAY) + 1.0, 3.0) / 3.0
            slot_t = (jnp.broadcast_to(start, (N_WAY, 3)), slerp(quat0, tilted, u), jnp.arange(N_WAY) < 3)
            quat0 = jnp.where(acts & turn, tilted, quat0)
            # 4. after a release, back to the rest pose
            slot_r = approach(start, self.rest_pos[i], quat0, self.rest_quat[i], 0.0, True)
            pos, quat, way = (jnp.stack(x) for x in zip(slot_g, slot_c, slot_t, slot_r))
            exists = jnp.stack([grasped, placing, acts & turn, released])
            order = jnp.argsort(~exists, stable=True)
            out.append(dict(
                pos=pos[order], quat=quat[order], way=(way & exists[:, None])[order], exists=exists[order],
                grasp=jnp.stack([jnp.where(grasped, g_obj, -1), -1, -1, -1]).astype(jnp.int32)[order],
                release=jnp.stack([False, released & ~turn, released, False])[order],
                allowed=jnp.stack([allowed_g, allowed_c, ride_c, ride_c])[order]))
        return jax.tree.map(lambda *x: jnp.stack(x), *out)

    # ---------------------------------------------------------------- the checks
    def reach_failure(self, pos, way):
        """The host's reach check: the first joint plan with a waypoint out of reach and every agent
        out of reach in it, each with its first such point (its target before its way). Returns
        (failed, first agent, plan, its point, (n,) agents out of reach, (n, 3) their points)."""
        ok = jnp.stack([self.reach[i].ok(pos[i], jnp) for i in range(self.n)])        # (n, P, W)
        fail = way & ~ok
        last = jnp.maximum(way.sum(-1, keepdims=True) - 1, 0)
        w = jnp.arange(N_WAY)
        rank = jnp.where(w == last, 0, w + 1)                                       # the target first
        k = jnp.argmax(fail.any((0, 2)))
        out = fail[:, k].any(-1)
        first_w = jnp.argmin(jnp.where(fail[:, k], rank[:, k], N_WAY + 1), -1)
        xyz = pos[jnp.arange(self.n), k, first_w]
        agent = jnp.argmax(out)
        return fail.any(), agent, k, xyz[agent], out & fail.any(), xyz

    def solve(self, q0, p0, R0, plans, held, rel, obj, key):
        """IK along every agent's waypoints (flattened plan by plan) at once, each seeded by that
        agent's previous solution, with the host's collision retry under each plan's context
        (what is held, where the objects are, the allowed pairs; grasps and releases at each plan's
        end, as `MotionPlanner.plan`): the (P * W + 1, nq_arms) joint path of waypoint
        configurations (the start first; an agent keeps its configuration through invalid
        waypoints), (P * W, n) success, and the plans' contexts ((P, n) held, (P, n, 7) relative
        poses, (P, 7 n_obj) object poses, (P, L, L) allowed pairs)."""
        allowed = (plans["allowed"] & plans["exists"][..., None, None]).any(0)
        n = self.n

        def skip(q, pos, quat, valid, key, q_plan, ctx):       # no agent has this waypoint: nothing to solve
            return q, jnp.ones(n, bool), jnp.zeros((n, 3), jnp.float32), jnp.zeros((n, 3, 3), jnp.float32)

        def step(carry, x):
            q, p, R, q_plan, held, rel, obj = carry
            pos, quat, valid, key, k, w = x
            q_plan = jnp.where(w == 0, q, q_plan)
            q, ok, p_new, R_new = self.branch(valid.any(), self.solve_waypoint, skip, q, pos, quat, valid, key, q_plan,
                                           (held, rel, obj, allowed[k]))
            p = jnp.where(valid[:, None], p_new, p)
            R = jnp.where(valid[:, None, None], R_new, R)
            ctx = (held, rel, obj)
            ended = self.plan_end(plans, k, held, rel, obj, p, R)
            held, rel, obj = jax.tree.map(lambda a, b: jnp.where(w == N_WAY - 1, a, b), ended, ctx)
            return (q, p, R, q_plan, held, rel, obj), (q, ok, ctx)

        flat = lambda x: jnp.moveaxis(x.reshape((self.n, N_SLOTS * N_WAY) + x.shape[3:]), 0, 1)
        index = jnp.arange(N_SLOTS * N_WAY)
        xs = (flat(plans["pos"]), flat(plans["quat"]), flat(plans["way"]), jax.random.split(key, N_SLOTS * N_WAY),
              index // N_WAY, index % N_WAY)
        _, (qs, ok, ctx) = jax.lax.scan(step, (q0, p0, R0, q0, held, rel, obj), xs)
        first = jnp.arange(N_SLOTS) * N_WAY
        return jnp.concatenate([q0[None], qs]), ok, (*(x[first] for x in ctx), allowed)

    def plan_end(self, plans, k, held, rel, obj, p, R):
        """The grasps and releases at the end of joint plan k (the sites at p (n, 3), R (n, 3, 3)):
        the next plan's (held, rel, obj), as the host's `MotionPlanner.plan` does between plans."""
        for i in range(self.n):
            o = jnp.maximum(held[i], 0)
            drop = plans["release"][i, k] & (held[i] >= 0)
            pose = collision.apply_pose(p[i], R[i], rel[i], jnp)
            obj = jnp.where(drop, jax.lax.dynamic_update_slice(obj, pose, (7 * o,)), obj)
            held = held.at[i].set(jnp.where(drop, -1, held[i]))
            g = plans["grasp"][i, k]
            og = jnp.maximum(g, 0)
            r = collision.relative_pose(p[i], R[i], jax.lax.dynamic_slice(obj, (7 * og,), (3,)),
                                        jax.lax.dynamic_slice(obj, (7 * og + 3,), (4,)), jnp)
            held = held.at[i].set(jnp.where(g >= 0, g, held[i]))
            rel = rel.at[i].set(jnp.where(g >= 0, r, rel[i]))
        return held, rel, obj

    def collide(self, path, ctx, key):
        """The joint path's collisions, as `MotionPlanner.plan` checks them: (collided, the failing
        segment's plan, its (L, L) pairs, segments rescued by a via). Every segment's `samples`
        configurations, then the vias of the first `via_segments` colliding segments (`n_vias`
        each, both halves), go through one `lax.scan` over chunks of `chunk` configurations, so one
        compiled `MjxChecker.one` serves both; a chunk runs (`cond_any`: for every lane of a batch
        or none) only where one of its segments moves, a via chunk only where a segment collides."""
        S, nq, V, nv, C = self.samples, self.space.nq_arms, self.via_segments, self.n_vias, self.chunk
        n_seg = N_SLOTS * N_WAY
        qa, qb = path[:-1], path[1:]
        plan_of = jnp.arange(n_seg) // N_WAY
        trivial = jnp.all(jnp.abs(qa - qb) <= 1e-8 + 1e-5 * jnp.abs(qb), -1)       # np.allclose: not checked
        u = jnp.arange(1, S + 1, dtype=jnp.float32) / S
        n_str, n_via = -(-n_seg * S // C), -(-V * nv * 2 * S // C)
        straight = (qa[:, None] + (qb - qa)[:, None] * u[None, :, None]).reshape(-1, nq)
        straight = jnp.concatenate([straight, jnp.broadcast_to(straight[-1], (n_str * C - n_seg * S, nq))])
        straight_plan = jnp.minimum(jnp.arange(n_str * C) // (S * N_WAY), N_SLOTS - 1)
        rows = jnp.stack([path[k * N_WAY:(k + 1) * N_WAY + 1] for k in range(N_SLOTS)])
        moves = jnp.ptp(rows, 1) > 1e-9
        moving = jnp.stack([moves[:, s].any(-1) for s in self.slices], -1)[:, self.col_agent]   # (P, nq): the via noise's arms
        noise = jax.random.normal(key, (V, nv, nq)) * self.via_scales[None, :, None] * self.col_scale

        def vias(colliding):
            """The first V colliding segments (in order) and their via half-segments' configurations."""
            idx = jnp.argsort(~colliding, stable=True)[:V]
            via = jnp.clip(0.5 * (qa[idx] + qb[idx])[:, None] + noise * moving[plan_of[idx]][:, None], self.lo, self.hi)
            a, b = qa[idx][:, None, None], qb[idx][:, None, None]
            halves = jnp.concatenate([a + (via[:, :, None] - a) * u[:, None], via[:, :, None] + (b - via[:, :, None]) * u[:, None]], 2)
            Q = halves.reshape(-1, nq)
            Q = jnp.concatenate([Q, jnp.broadcast_to(Q[-1], (n_via * C - len(Q), nq))])
            plans = jnp.repeat(plan_of[idx], nv * 2 * S, total_repeat_length=V * nv * 2 * S)
            return idx, Q, jnp.concatenate([plans, jnp.broadcast_to(plans[-1], (n_via * C - len(plans),))])

        def chunk(carry, t):
            seg_hits, via_hit = carry
            colliding = ~trivial & seg_hits.any((1, 2))
            _, vq, vplan = vias(colliding)
            is_via = t >= n_str
            c = jnp.where(is_via, t - n_str, t) * C
            Q = jnp.where(is_via, jax.lax.dynamic_slice_in_dim(vq, c, C), jax.lax.dynamic_slice_in_dim(straight, c, C))
            plan = jnp.where(is_via, jax.lax.dynamic_slice_in_dim(vplan, c, C), jax.lax.dynamic_slice_in_dim(straight_plan, c, C))
            held, rel, obj, allowed = jax.tree.map(lambda x: x[plan], ctx)
            at = c + jnp.arange(C)
            live = ~jnp.append(trivial, True)[jnp.minimum(at // S, n_seg)]       # its segments that move
            hits = self.branch(jnp.where(is_via, colliding.any(), live.any()), jax.vmap(self.checker.one),
                            lambda *_: jnp.zeros((C,) + seg_hits.shape[1:], bool), Q, obj, held, rel, allowed)
            seg_hits = jnp.where(is_via, seg_hits, seg_hits.at[at // S].max(hits, mode="drop"))
            via_hit = jnp.where(is_via, via_hit.at[at // (2 * S)].max(hits.any((1, 2)), mode="drop"), via_hit)
            return (seg_hits, via_hit), None

        # zeros that depend on the path: a vmapped scan sees its carry batched from the start (one
        # batching pass over the body, not two)
        L = self.space.L
        init = (trivial[:, None, None] & jnp.zeros((L, L), bool), trivial[0] & jnp.zeros(V * nv, bool))
        (pairs, via_hit), _ = jax.lax.scan(chunk, init, jnp.arange(n_str + n_via))
        colliding = ~trivial & pairs.any((1, 2))
        idx = jnp.argsort(~colliding, stable=True)[:V]
        rescued = jnp.zeros_like(colliding).at[idx].set(colliding[idx] & (~via_hit.reshape(V, nv)).any(1))
        failing = colliding & ~rescued
        f = jnp.argmax(failing)
        collided = failing.any()
        used = (rescued & ((jnp.arange(n_seg) < f) | ~collided)).sum()
        return collided, plan_of[f], pairs[f] & collided, used.astype(jnp.int32)

    # ---------------------------------------------------------------- the plan
    def plan(self, state, joint_action, key) -> ArmMotion:
        """The arms' plan of a joint action from `state` (see the module docstring)."""
        env = self.env
        a = jnp.asarray(joint_action, jnp.int32)
        sym = env.symbolic(state)
        rules = env.check(sym, a)
        moves = env.motion(sym, state, a)
        planned = jnp.all(rules == codes.OK) & jnp.any(a != codes.WAIT)
        q0 = state.arm_q
        p, R = self.site_poses(q0)
        held, rel = self.holding(state, p, R)
        plans = self.plans(state, a, moves, env.arm_put_on(sym, a), env.arm_carry(sym, a), held, p, R)
        out_of_reach, r_agent, r_plan, r_xyz, unreachable, unreachable_xyz = self.reach_failure(plans["pos"], plans["way"])
        # Everything is computed and then masked (no lax.cond: under vmap it runs both branches
        # anyway, and nested batched conds multiplied the trace time).
        k_ik, k_via = jax.random.split(key)
        # a joint action that does not pass the rules moves nothing (the step runs none of it)
        path, ok, ctx = self.solve(q0, p, R, dict(plans, way=plans["way"] & planned), held, rel, state.qpos, k_ik)
        fail = ~jnp.moveaxis(ok, 0, 1).reshape(self.n, N_SLOTS, N_WAY)
        i, k, w = jnp.meshgrid(jnp.arange(self.n), jnp.arange(N_SLOTS), jnp.arange(N_WAY), indexing="ij")
        order = ((k * self.n + i) * N_WAY + w).ravel()
        i_agent, i_plan, fw = jnp.unravel_index(jnp.argmin(jnp.where(fail.ravel(), order, order.size)), fail.shape)
        i_xyz = plans["pos"][i_agent, i_plan, fw]
        collided, c_plan, pairs, used = self.collide(path, ctx, k_via)
        held_f, q_end = ctx[0][c_plan], path[-1]
        go = planned & ~out_of_reach
        ik_failed = go & fail.any()
        collided = go & ~ik_failed & collided
        pairs = pairs & collided
        out_of_reach = planned & out_of_reach
        code = jnp.where(out_of_reach, motion.OUT_OF_REACH,
                         jnp.where(ik_failed, motion.IK_FAILED, jnp.where(collided, motion.COLLISION, motion.OK)))
        agent = jnp.where(out_of_reach, r_agent, jnp.where(ik_failed, i_agent, -1))
        # a collision names every agent in a colliding pair, an object standing for its holder
        inv = (pairs | pairs.T).any(1)
        in_pair = inv[:self.n] | ((held_f >= 0) & inv[self.n + jnp.maximum(held_f, 0)])
        hit = jnp.where(code == motion.COLLISION, in_pair, jnp.where(out_of_reach, unreachable, jnp.arange(self.n) == agent))
        return ArmMotion(
            codes=jnp.where(hit, CODES[code], codes.OK).astype(jnp.int32), code=code.astype(jnp.int32),
            agent=agent.astype(jnp.int32),
            plan=jnp.where(out_of_reach, r_plan, jnp.where(ik_failed, i_plan, jnp.where(collided, c_plan, -1))).astype(jnp.int32),
            xyz=jnp.where(out_of_reach, r_xyz, i_xyz), unreachable=unreachable & out_of_reach,
            unreachable_xyz=unreachable_xyz, pairs=pairs, arm_q_end=jnp.where(code == motion.OK, q_end, q0),
            vias=used, planned=planned)
