"""Motions that can fail: RoCo's waypoints, IK at each, joint-space paths of
all arms at once checked for collisions, batched random via-configurations when a straight
segment collides, outcomes as data and as RoCo's sentences, and execution of a found path.

An agent's action becomes one or more *plans* (RoCo's convention), built from the task's scripted
motion by `verify.ArmVerifier.action_plans` (the one path from a joint action to plans; the
jitted planner mirrors it): to the grasp point and grasp; to the place point, carrying; DUMP's
turn of the tool by `DUMP_TILT`; after a release, back to the rest pose. A plan is a list of
end-effector pose targets (`approach`): a lift to `LIFT_Z` when the start is lower, a few points
interpolated at that height, a hover `HOVER` (0.1 m) above the target, the target. All agents'
plan k run at the same time (a joint plan; an agent with fewer waypoints or plans stays where it is).

`MotionPlanner.plan(...)` checks, in RoCo's order:
1. reach: every waypoint of every agent within `ik.reach_of(arm)` -> OUT_OF_REACH, naming every
   agent out of reach in the first plan where one is (its first point);
2. IK: per agent, waypoint by waypoint, seeded by the previous waypoint's solution (one DLS run
   from the seed, then the full restart set of `IKConfig` if that fails) -> IK_FAILED (agent, xyz);
   as in RoCo, a solution counts only when the waypoint's joint configuration is collision-free
   (one check; the agents solved before at theirs, the others where they are), else the other
   successful restarts nearest the seed first, then one more batch (`_retry`); when all collide
   the first choice stays and step 3 reports it;
3. collision: the joint path of all arms, straight in joint space between consecutive waypoint
   configurations, checked at `samples` configurations per segment (`collision.py`); a colliding
   segment tries `n_vias` random via-configurations at once and takes the first (in sample order)
   whose two half-segments are free -> COLLISION with the colliding pairs of the straight
   segment.
The result carries the codes, RoCo's sentence (`PlanResult.text`), the dense joint path with the
held objects and the planned final object poses; `execute_kinematic` writes it into a MuJoCo
state (the faster of the two execution options, both measured in docs/arms-motion.md).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from readjax.envs.rocobench.arms import collision, ik
from readjax.envs.rocobench.arms import scene as arm_scene_mod
from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()

# RoCo lifts to z = 0.3 in its world, whose table top is at z = 0.15 (ROCO_ORIGIN): 0.15 m here.
LIFT_Z = 0.3 - arm_scene_mod.ROCO_ORIGIN[2]
HOVER = 0.1            # hover 0.1 m above the grasp / put point
N_INTERP = 2           # points interpolated at the lift height between start and target
DUMP_TILT = 1.2        # rad the tool turns about its x axis for DUMP

OK, OUT_OF_REACH, IK_FAILED, COLLISION = range(4)
CODE_NAMES = ("ok", "out_of_reach", "ik_failed", "collision")


def fmt_xyz(p) -> str:
    return "(" + ", ".join(f"{float(x):.2f}" for x in p) + ")"


def reach_text(agent, xyz=None) -> str:
    """RoCo's reach line; `agent` may be a list of (agent, xyz), every arm out of reach (RoCo lists
    each robot whose target it cannot reach)."""
    pairs = [(agent, xyz)] if isinstance(agent, str) else list(agent)
    return "Reachability failed: Out of reach: " + ", ".join(f"{a} {fmt_xyz(p)}" for a, p in pairs)


def ik_text(agent, xyz) -> str:
    return f"IK failed: on {agent} {fmt_xyz(xyz)}"


def collision_text(pairs) -> str:
    return "Collision detected: collided object pairs: " + ", ".join(pairs)


# ---------------------------------------------------------------- waypoints
@dataclasses.dataclass
class ArmPlan:
    """One agent's part of one joint plan: pose targets, what it holds during the plan (an object
    name or None), whether it grasps `grasp` at the end, and extra allowed pairs."""
    poses: list                                  # [(xyz (3,), quat (4,))]
    holds: str | None = None
    grasp: str | None = None                     # object grasped at the end of the plan
    release: bool = False                        # lets go of what it holds at the end
    allowed: tuple = ()                          # (name, name) pairs allowed during the plan


def slerp(q0, q1, u):
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + u * (q1 - q0)
    else:
        th = np.arccos(dot)
        q = (np.sin((1 - u) * th) * q0 + np.sin(u * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q)


def approach(start, target, quat_start, quat, *, hover=HOVER, lift_z=LIFT_Z, n_interp=N_INTERP, lift=True):
    """RoCo-style waypoints from `start` to `target`: up to the lift height when lower, a few
    points interpolated there, the hover point above the target, the target. Orientation is
    slerped from `quat_start` to `quat` over the way. Without `lift`, a straight line
    (n_interp points) along the table (a sweep)."""
    p0, p1 = np.asarray(start, float), np.asarray(target, float)
    if not lift:
        pts = [p0 + (p1 - p0) * (k + 1) / (n_interp + 1) for k in range(n_interp)] + [p1]
    else:
        hov = p1 + np.array([0.0, 0.0, hover])
        h = max(lift_z, p0[2], hov[2])
        pts = []
        if p0[2] < h - 1e-3:
            pts.append(np.array([p0[0], p0[1], h]))
        for k in range(n_interp):
            u = (k + 1) / (n_interp + 1)
            xy = p0[:2] + (p1[:2] - p0[:2]) * u
            pts.append(np.array([xy[0], xy[1], h]))
        pts.append(np.array([p1[0], p1[1], h]))
        if hov[2] < h - 1e-3:
            pts.append(hov)
        if hover > 0:
            pts.append(p1)
    out = []
    for k, p in enumerate(pts):
        out.append((p, slerp(quat_start, quat, (k + 1) / len(pts))))
    return out


def tilt(quat, angle):
    """The orientation turned by `angle` about its own x axis (the dustpan's dump)."""
    c, s = np.cos(angle / 2), np.sin(angle / 2)
    return collision.quat_mul(np.asarray(quat, float), np.array([c, s, 0.0, 0.0]), np)


# ---------------------------------------------------------------- results
@dataclasses.dataclass
class PlanResult:
    code: int
    agent: str | None = None                 # failing agent (reach: the first of `unreachable`; IK)
    xyz: np.ndarray | None = None            # its failing target
    unreachable: tuple = ()                  # reach: (agent, xyz) of every agent out of reach in the failing plan
    pairs: tuple = ()                        # colliding pairs (collision)
    plan_index: int = -1                     # which joint plan failed
    path: np.ndarray | None = None           # (T, nq_arms) dense joint path of every plan, in order
    path_plan: np.ndarray | None = None      # (T,) which plan each path row belongs to
    waypoints_q: list = dataclasses.field(default_factory=list)   # per plan (W + 1, nq_arms), start included
    events: list = dataclasses.field(default_factory=list)        # per plan: {agent: ("grasp", obj) | ("release", obj)}
    releases: list = dataclasses.field(default_factory=list)      # per plan: agents letting go at its end (held or riding objects)
    holdings: list = dataclasses.field(default_factory=list)      # per plan: Holding during it
    object_final: dict = dataclasses.field(default_factory=dict)  # object -> planned (7,) pose after release
    collision_q: np.ndarray | None = None    # first colliding configuration of the failing segment
    contacts: list = dataclasses.field(default_factory=list)     # its contacts by geom (host check)
    vias: int = 0                            # segments rescued by a via-configuration
    checked: int = 0                         # configurations collision-checked along the path
    ik_checked: int = 0                      # waypoint configurations checked for IK solutions (stage 2)
    timings: dict = dataclasses.field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.code == OK

    @property
    def name(self) -> str:
        return CODE_NAMES[self.code]

    @property
    def text(self) -> str:
        if self.code == OUT_OF_REACH:
            return reach_text(self.unreachable or [(self.agent, self.xyz)])
        if self.code == IK_FAILED:
            return ik_text(self.agent, self.xyz)
        if self.code == COLLISION:
            return collision_text(self.pairs)
        return ""


# ---------------------------------------------------------------- the planner
class MotionPlanner:
    """Plans the joint motion of every arm of an `ArmScene`. `checker` is "host" (C MuJoCo) or
    "mjx" (batched; on a CPU the host checker is faster for the few hundred configurations of one
    plan, MJX pays off for the via batch on an accelerator)."""

    def __init__(self, sc: arm_scene_mod.ArmScene, checker: str = "host", ik_config: ik.IKConfig = ik.IKConfig(),
                 samples: int = 12, n_vias: int = 64, via_scale=(0.3, 0.6, 1.0), seed: int = 0,
                 move_idle: bool = False, retry_restarts: int = 8):
        self.scene = sc
        self.space = collision.CollisionSpace(sc)
        self.host = collision.HostChecker(self.space)
        self.checker = self.host if checker == "host" else collision.MjxChecker(self.space)
        self.ik = [ik.make_ik(a, ik_config, host=True) for a in sc.arms]
        self.reach = [ik.reach_of(a) for a in sc.arms]
        self.samples, self.n_vias, self.via_scale = samples, n_vias, via_scale
        self.move_idle = move_idle
        self.retry_restarts = retry_restarts     # IK restarts drawn anew when every successful one collides
        self.host_chunk = 8
        self.rng = np.random.default_rng(seed)
        self.agents = self.space.agents

    # -- helpers
    def home(self) -> np.ndarray:
        return self.space.home.copy()

    def tool_pose(self, q, agent: str):
        """(xyz, quat) of an agent's grasp site at the arm configuration q."""
        i = self.agents.index(agent)
        p, R = self.host.site_poses(q)
        return p[i], ik.mat_to_quat(R[i], np)

    def solve_ik(self, i, seed_q, xyz, quat, collides=None):
        """Agent i's IK at (xyz, quat): one DLS run from the seed, the restarts of `HostIK.solve`
        when it fails. With `collides` (arm i's q -> whether the joint configuration collides), a
        solution that collides is retried as RoCo's IK does (`_retry`)."""
        solver = self.ik[i]
        r = solver.solve_from(np.asarray(seed_q)[None], xyz, quat, q0=seed_q)
        if collides is not None and (not r.success or collides(r.q)):
            return self._retry(i, seed_q, xyz, quat, collides, r)
        if not r.success:
            r = solver.solve(self.rng, seed_q, xyz, quat)
        return r

    def _retry(self, i, seed_q, xyz, quat, collides, seeded):
        """RoCo counts an IK solution only when its configuration is collision-free: the successful
        restarts nearest the seed first (`ik.select_restart`'s order), then `retry_restarts` new ones, the
        first free one; when every one collides, the first choice (the seeded run's, else the
        nearest restart's) stays and the collision is reported in stage 3. Restart 0 of a batch
        is the seed, already run (`seeded`), so it is left out: 1 + 11 + 8 = 20 runs at most, RoCo's
        20 restarts. The first batch draws what `HostIK.solve` would, so the first choice is the
        solution taken without the retry."""
        solver = self.ik[i]
        first = seeded if seeded.success else None
        for n in (solver.cfg.restarts - 1, self.retry_restarts):
            starts = solver.starts(self.rng, seed_q, xyz)[1:1 + n]
            found = sorted((r for r in solver.solve_each(starts, xyz, quat) if r.success),
                           key=lambda r: np.linalg.norm(r.q - seed_q))
            for r in found:
                if not collides(r.q):
                    return r
            if first is None:
                if not found:
                    return seeded                                    # no restart succeeds: IK failed
                first = found[0]
        return first

    def _collides(self, q, s, qi, obj_qpos, holding, allowed) -> bool:
        """Whether the joint configuration q with the arm slice s at qi collides: one check, as
        stage 3 checks a segment's end."""
        q = q.copy()
        q[s] = qi
        return bool(self.checker.check(q, obj_qpos, holding, allowed).any())

    def _allowed(self, plans, k, hold):
        """The (L, L) allowed pairs of joint plan k: the agents' `ArmPlan.allowed`, None standing
        for the agent itself or for what it holds at the plan's start."""
        sp, pairs = self.space, []
        for i, agent in enumerate(self.agents):
            ap = plans.get(agent, [])
            if k < len(ap):
                for a, b in ap[k].allowed:
                    held_name = sp.objects[hold.held[i]] if hold.held[i] >= 0 else None
                    pairs.append((agent if a is None else a, b if b is not None else held_name))
        return collision.allow(sp, [(a, b) for a, b in pairs if a is not None and b is not None])

    def _grasp_release(self, plans, k, q_end, obj_qpos, hold):
        """The grasps and releases at the end of joint plan k (arms at q_end): updates `obj_qpos`
        (released objects where they were let go) and `hold` in place; returns the plan's events
        {agent: ("grasp" | "release", object)} and the released objects' poses."""
        sp, events, final = self.space, {}, {}
        p_end, R_end = self.host.site_poses(q_end, obj_qpos)
        for i, agent in enumerate(self.agents):
            ap = plans.get(agent, [])
            if k >= len(ap):
                continue
            if ap[k].release and hold.held[i] >= 0:
                o = int(hold.held[i])
                pose = collision.apply_pose(p_end[i], R_end[i], hold.rel[i], np)
                obj_qpos[7 * o:7 * o + 7] = pose
                final[sp.objects[o]] = pose
                events[agent] = ("release", sp.objects[o])
                hold.held[i] = -1
            if ap[k].grasp is not None:
                o = sp.obj_index(ap[k].grasp)
                hold.held[i] = o
                hold.rel[i] = collision.relative_pose(p_end[i], R_end[i], obj_qpos[7 * o:7 * o + 3],
                                                      obj_qpos[7 * o + 3:7 * o + 7])
                events[agent] = ("grasp", ap[k].grasp)
        return events, final

    def segment(self, qa, qb, obj_qpos, holding, allowed, start=False):
        """(S, nq) configurations along the straight segment qa -> qb (qb included, qa only with
        `start`)."""
        u = np.linspace(0.0 if start else 1.0 / self.samples, 1.0, self.samples)
        return qa[None] + (qb - qa)[None] * u[:, None]

    def check_segment(self, qa, qb, obj_qpos, holding, allowed):
        """Colliding pairs (an (L, L) matrix, any sample) of the straight segment."""
        Q = self.segment(qa, qb, obj_qpos, holding, allowed)
        M = self.checker.check_batch(Q, obj_qpos, holding, allowed)
        return M.any(0), len(Q)

    def via_search(self, qa, qb, obj_qpos, holding, allowed, moving=None):
        """A batch of random via-configurations around the segment's midpoint (perturbed by
        normal noise of `via_scale` rad on the hinges, a third of it in m on the slides, of the
        moving arms only unless `move_idle`), all checked at once; returns the first whose both
        half-segments are free, or None. Also returns the number of configurations checked."""
        sp = self.space
        mid = 0.5 * (qa + qb)
        n = self.n_vias
        scales = np.repeat(np.asarray(self.via_scale, float), -(-n // len(self.via_scale)))[:n]
        noise = self.rng.normal(size=(n, sp.nq_arms)) * scales[:, None]
        slide_cols = np.array([s.start for s in sp.arm_slices])
        noise[:, slide_cols] /= 3.0
        if moving is not None and not self.move_idle:
            mask = np.zeros(sp.nq_arms, bool)
            for i, s in enumerate(sp.arm_slices):
                mask[s] = moving[i]
            noise *= mask[None]
        vias = np.clip(mid[None] + noise, sp.lo, sp.hi)
        S = self.samples
        u = np.linspace(1.0 / S, 1.0, S)
        # The MJX checker takes the whole batch at once (vmapped); the host one goes through it in
        # chunks of `host_chunk` vias and stops at the first chunk with a free via.
        step = n if isinstance(self.checker, collision.MjxChecker) else self.host_chunk
        checked = 0
        for c in range(0, n, step):
            V = vias[c:c + step]
            first = qa[None, None] + (V - qa)[:, None] * u[None, :, None]           # (n, S, nq)
            second = V[:, None] + (qb - V)[:, None] * u[None, :, None]
            Q = np.concatenate([first, second], 1).reshape(-1, sp.nq_arms)
            M = self.checker.check_batch(Q, obj_qpos, holding, allowed).reshape(len(V), 2 * S, sp.L, sp.L)
            checked += len(Q)
            free = ~M.any(axis=(1, 2, 3))
            if free.any():
                return V[int(np.argmax(free))], checked
        return None, checked

    # -- the plan
    def plan(self, q_start, obj_qpos, plans: dict, holding: collision.Holding | None = None) -> PlanResult:
        """Plan `plans` ({agent: [ArmPlan, ...]}; agents left out wait) from the arm configuration
        `q_start` (nq_arms,) with the objects at `obj_qpos` (7 * n_objects,). `holding`: what is
        held at the start (default nothing). In RoCo's order: 1. reach, 2. IK, 3. collisions; the
        first stage that fails gives the result."""
        t0 = time.perf_counter()
        n_ag = len(self.agents)
        q_start = np.asarray(q_start, float)
        obj_qpos = np.asarray(obj_qpos, float).copy()
        holding = holding or collision.Holding.none(n_ag)
        n_plans = max([len(v) for v in plans.values()] + [0])
        res = PlanResult(OK)
        if not self._check_reach(plans, n_plans, res):
            res.timings["total_s"] = time.perf_counter() - t0
            return res
        t1 = time.perf_counter()
        stages = self._solve_stages(q_start, obj_qpos, plans, n_plans, holding, res)
        if stages is None:
            res.timings.update(ik_s=time.perf_counter() - t1, total_s=time.perf_counter() - t0)
            return res
        res.timings["ik_s"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        self._check_path(q_start, plans, stages, res)
        res.timings.update(collision_s=time.perf_counter() - t2, total_s=time.perf_counter() - t0)
        return res

    def _check_reach(self, plans: dict, n_plans: int, res: PlanResult) -> bool:
        """Stage 1: every waypoint of every plan within its arm's reach. False when one is not: `res`
        then names every agent out of reach in the first plan with one (its first point out of reach)."""
        for k in range(n_plans):
            for i, agent in enumerate(self.agents):
                ap = plans.get(agent, [])
                if k < len(ap):
                    poses = ap[k].poses[-1:] + ap[k].poses[:-1]        # the target first, then the way
                    bad = [p for p, _ in poses if not bool(self.reach[i].ok(p, np))]
                    if bad:                                           # this agent's first point out of reach
                        res.unreachable += ((agent, np.asarray(bad[0])),)
            if res.unreachable:                                       # every agent out of reach in plan k
                (res.agent, res.xyz), res.code, res.plan_index = res.unreachable[0], OUT_OF_REACH, k
                return False
        return True

    def _solve_stages(self, q_start, obj_qpos, plans: dict, n_plans: int, holding: collision.Holding, res: PlanResult):
        """Stage 2: IK, per agent, per waypoint, seeded by the previous solution; what is held, where
        the objects are and the allowed pairs during each plan (grasps and releases at its end), for
        the IK's collision retries and stage 3. Per plan (Qk: (W + 1, nq) waypoint configurations,
        objects, holding, allowed pairs, events, released objects' poses); None when IK fails (`res`
        says where)."""
        stages = []
        q = q_start.copy()
        hold = collision.Holding(holding.held.copy(), holding.rel.copy())
        for k in range(n_plans):
            W = max(len(plans[a][k].poses) for a in plans if k < len(plans[a]))
            Qk = np.tile(q, (W + 1, 1))
            obj_k, hold_k = obj_qpos.copy(), collision.Holding(hold.held.copy(), hold.rel.copy())
            allowed = self._allowed(plans, k, hold)
            for i, agent in enumerate(self.agents):
                ap = plans.get(agent, [])
                if k < len(ap) and not self._solve_agent(i, ap[k], k, q, Qk, obj_k, hold_k, allowed, res):
                    return None
            events, final = self._grasp_release(plans, k, Qk[-1], obj_qpos, hold)
            stages.append((Qk, obj_k, hold_k, allowed, events, final))
            q = Qk[-1].copy()
        return stages

    def _solve_agent(self, i: int, arm_plan: ArmPlan, k: int, q, Qk, obj_k, hold_k, allowed, res: PlanResult) -> bool:
        """Agent i's IK at each waypoint of its joint plan k, from its part of `q`, into its columns of
        `Qk` (done early, it stays at its last). False when one has no solution (`res` says which)."""
        s = self.space.arm_slices[i]
        qi = q[s].copy()
        for w, (p, quat) in enumerate(arm_plan.poses):
            def collides(qc, row=Qk[w + 1]):
                res.ik_checked += 1
                return self._collides(row, s, qc, obj_k, hold_k, allowed)
            r = self.solve_ik(i, qi, p, quat, collides)
            if not r.success:
                res.code, res.agent, res.xyz, res.plan_index = IK_FAILED, self.agents[i], np.asarray(p), k
                return False
            qi = np.asarray(r.q, float)
            Qk[w + 1, s] = qi
        Qk[len(arm_plan.poses) + 1:, s] = qi        # done early: stay
        return True

    def _check_path(self, q_start, plans: dict, stages: list, res: PlanResult) -> None:
        """Stage 3: collisions along the joint path, plan by plan. Fills `res` (the dense path, each
        plan's waypoints, events, releases and holding, the objects' final poses), or stops at the
        first segment that collides with no via-configuration to free it (`res` says which)."""
        path, path_plan = [q_start[None]], [np.array([-1])]
        for k, (Qk, obj_k, hold, allowed, events, final) in enumerate(stages):
            res.holdings.append(hold)
            rows = self._plan_rows(k, Qk, obj_k, hold, allowed, res)
            if rows is None:
                return
            if rows:
                rows = np.concatenate(rows)
                path.append(rows)
                path_plan.append(np.full(len(rows), k))
            res.waypoints_q.append(Qk)
            res.object_final.update(final)
            res.events.append(events)
            res.releases.append(tuple(a for a in self.agents if k < len(plans.get(a, [])) and plans[a][k].release))
        res.path = np.concatenate(path)
        res.path_plan = np.concatenate(path_plan)

    def _plan_rows(self, k: int, Qk, obj_k, hold, allowed, res: PlanResult):
        """The dense path of joint plan k, segment by segment (through a via-configuration where the
        straight segment collides), as a list of (S, nq) blocks; None when a segment collides and
        no via frees it (the collision recorded in `res`)."""
        sp = self.space
        moving = [not np.allclose(Qk[0, s], Qk[-1, s]) or np.ptp(Qk[:, s], 0).max() > 1e-9
                  for s in sp.arm_slices]
        rows = []
        for w in range(len(Qk) - 1):
            qa, qb = Qk[w], Qk[w + 1]
            if np.allclose(qa, qb):
                continue
            M, n = self.check_segment(qa, qb, obj_k, hold, allowed)
            res.checked += n
            if M.any():
                via, n = self.via_search(qa, qb, obj_k, hold, allowed, moving)
                res.checked += n
                if via is None:
                    self._record_collision(k, M, qa, qb, obj_k, hold, allowed, res)
                    return None
                res.vias += 1
                u = np.linspace(1.0 / self.samples, 1.0, self.samples)[:, None]
                rows += [qa + (via - qa) * u, via + (qb - via) * u]
            else:
                rows.append(self.segment(qa, qb, obj_k, hold, allowed))
        return rows

    def _record_collision(self, k: int, M, qa, qb, obj_k, hold, allowed, res: PlanResult) -> None:
        """The collision of segment qa -> qb of plan k in `res`: its colliding pairs `M`, and the
        first configuration along it with contacts (host check) and those contacts."""
        res.code, res.pairs, res.plan_index = COLLISION, tuple(self.space.pair_names(M)), k
        for qc in self.segment(qa, qb, obj_k, hold, allowed):
            found = self.host.contacts(qc, obj_k, hold, allowed)
            if found:
                res.collision_q, res.contacts = qc, found
                break


# ---------------------------------------------------------------- execution
def _events_at(res: PlanResult):
    """Path row index after which each plan's grasp/release events happen."""
    ends = {}
    for k in range(len(res.events)):
        rows = np.nonzero(res.path_plan == k)[0]
        ends[k] = int(rows[-1]) if len(rows) else (max(ends.values()) if ends else 0)
    return ends


def execute_kinematic(space: collision.CollisionSpace, res: PlanResult, obj_qpos, settle: int = 30,
                      on_frame=None) -> np.ndarray:
    """Write a found path into the scene kinematically: the arms' joints follow the path, a held
    object follows its gripper at its grasp pose (the weld, solved exactly), a released one stays
    where it was let go; then `settle` physics substeps with the arms held (actuators at the final
    configuration) let released objects come to rest. Returns the scene's qpos.

    Only the rows where something is grasped or released and the last one are needed for the
    outcome; with `on_frame(data)` (rendering) every row is written and shown."""
    sp, sc = space, space.scene
    m = sc.model
    d = mujoco.MjData(m)
    obj = np.asarray(obj_qpos, float).copy()
    ends = _events_at(res)
    rows = range(len(res.path)) if on_frame is not None else sorted(set(ends.values()) | {len(res.path) - 1})
    hold = res.holdings[0] if res.holdings else collision.Holding.none(len(sp.agents))
    k = 0
    for t in rows:
        q = res.path[t]
        if on_frame is not None or (hold.held >= 0).any():
            d.qpos[:] = sp.qpos(q, obj)
            mujoco.mj_kinematics(m, d)
            for i, o in enumerate(hold.held):
                if o >= 0:
                    R = d.site_xmat[sp.sites[i]].reshape(3, 3)
                    obj[7 * o:7 * o + 7] = collision.apply_pose(d.site_xpos[sp.sites[i]].copy(), R.copy(),
                                                                hold.rel[i], np)
                    d.qpos[7 * o:7 * o + 7] = obj[7 * o:7 * o + 7]
            if on_frame is not None:
                mujoco.mj_kinematics(m, d)
                on_frame(d)
        while k < len(res.events) and t == ends[k]:
            k += 1
            hold = res.holdings[k] if k < len(res.holdings) else collision.Holding.none(len(sp.agents))
            for agent, (what, name) in res.events[k - 1].items():
                if what == "release":
                    o = sp.obj_index(name)
                    obj[7 * o:7 * o + 7] = res.object_final[name]
    d.qpos[:] = sp.qpos(res.path[-1], obj)
    d.qvel[:] = 0
    d.ctrl[:] = 0
    for a in sc.arms:
        d.ctrl[list(a.actuators)] = d.qpos[list(a.qpos_adr)]
    for _ in range(settle):
        mujoco.mj_step(m, d)
    return d.qpos.copy()


def weld_scene(space: collision.CollisionSpace):
    """The scene with an inactive weld from every agent's tool body to every object (for
    simulating grasps with the arms' actuators); returns (model, {(agent, object): eq id})."""
    import xml.etree.ElementTree as ET
    sp, sc = space, space.scene
    root = ET.fromstring(sc.xml)
    eq = root.find("equality")
    if eq is None:
        eq = ET.SubElement(root, "equality")
    ids = {}
    base = sc.model.neq
    for a in sc.arms:
        for o in sp.objects:
            ids[(a.agent, o)] = base + len(ids)
            ET.SubElement(eq, "weld", {"name": f"{a.prefix}hold_{o}", "body1": f"{a.prefix}tool", "body2": o,
                                       "active": "false", "solref": "0.02 1"})
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode")), ids


def execute_actuated(model, weld_ids, space: collision.CollisionSpace, res: PlanResult, obj_qpos,
                     substeps: int = 2, settle: int = 60, unwelded=(), data_out: list | None = None) -> np.ndarray:
    """The other option: simulate the path with the arms' position actuators (ctrl follows the
    path, `substeps` physics substeps per row), grasps as welds from the tool body switched on at
    the grasp (their relative pose taken from the state then) and off at the release, `settle`
    substeps at the end. Returns the final qpos. Objects in `unwelded` get no weld (their grasp
    and release do nothing: benchmarks/sweep_push.py lets the broom push its cube); with
    `data_out`, the final MjData is appended to it."""
    sp, sc = space, space.scene
    d = mujoco.MjData(model)
    d.qpos[:] = sp.qpos(res.path[0], obj_qpos)
    d.ctrl[:] = 0
    mujoco.mj_forward(model, d)
    ends = _events_at(res)
    act = np.concatenate([np.asarray(a.actuators) for a in sc.arms])
    k = 0
    tool = {a.agent: model.body(f"{a.prefix}tool").id for a in sc.arms}
    for t, q in enumerate(res.path):
        d.ctrl[act] = q
        for _ in range(substeps):
            mujoco.mj_step(model, d)
        while k < len(res.events) and t == ends[k]:
            for agent, (what, name) in res.events[k].items():
                if name in unwelded:
                    continue
                e = weld_ids[(agent, name)]
                if what == "grasp":
                    b, o = tool[agent], model.body(name).id
                    rel_p = d.xmat[b].reshape(3, 3).T @ (d.xpos[o] - d.xpos[b])
                    rel_q = collision.quat_mul(collision.quat_conj(d.xquat[b], np), d.xquat[o], np)
                    model.eq_data[e, :3] = 0
                    model.eq_data[e, 3:6] = rel_p
                    model.eq_data[e, 6:10] = rel_q
                    d.eq_active[e] = 1
                else:
                    d.eq_active[e] = 0
            k += 1
    for _ in range(settle):
        mujoco.mj_step(model, d)
    if data_out is not None:
        data_out.append(d)
    return d.qpos.copy()
