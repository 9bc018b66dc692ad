"""The arms as the tabletop tasks' physical verification (docs/arms.md, "The
arms in the tasks"). Host code, outside jit.

A task made with `arms=True` (`readjax.envs.make("sort/sort1", arms=True)`, any family) owns one
`ArmVerifier`.
For a joint action that passes the task's rules (RoCo checks its task constraints first,
prompting/feedback.py `give_feedback`) and is not all WAIT, it builds each acting arm's plans
from the points today's scripted motion sends the mocap end-effectors to (`env.motion`: the grasp
point and the place point), plans the motion of all arms jointly from the configuration the last
executed motion left (`RocoState.arm_q`) with `MotionPlanner.plan`, and turns a failure into
per-agent violation codes (`codes.ARM_*`) and RoCo's feedback lines. Per agent:

- a grasp (Sort's PICK ... PLACE, Sandwich's PICK): to the grasp point (RoCo's waypoints), grasp;
- then to the place point holding it (Sort: over the panel, release; Sandwich's PICK: straight up
  to today's carrying height, still holding; PUT: over the target, release);
- after a release, back to its rest pose (the arm's home, or the task's rest point, `arm_rest`):
  the retreat that docs/arms-motion.md measured (RoCo's arms stay where they let go, and 39% of Sort's
  expert joint actions then collide). The arms start a reset there too.

Sweep's arms hold their tools from the start (`scene.TOOLS`: the grasp site sits at the tool's
grip, `ArmInfo.grip` above the task's end-effector point): MOVE is one plan to the cube; SWEEP
grasps the cube with the broom where it stands, carries it along the table into the dustpan, lets
go and rests; DUMP lifts the dustpan over the bin, turns it by `motion.DUMP_TILT` and rests
(`env.arm_carry`); the cubes in the dustpan ride in it (`env.arm_tool_welds`), unchecked.

Results are cached per (state, joint action) and planned with a random generator seeded by them,
so a re-check of the same proposal and the step that executes it cost one plan and give the same
answer on every rerun. The cache (2,048 plans; a plan pickles to 9-36 KB on sort4 and Y3_G3, so up to ~75 MB) belongs to the task object, which
`experiments.evaluate` makes once per task: methods that propose the same joint action in the same
state (RoCo, RoCo-L and RoCo-P with the noisy oracle; every method's first step of a seed) plan it
once in a sweep. Threads planning with one verifier at once each take a planner of their own (an
idle one, or one built for it; the lock guards only the cache and the idle planners), so that
concurrent episodes do not plan one at a time (two asking for the same plan at once both plan
it); a plan depends only on its key, so which planner runs it does not matter.
"""

from __future__ import annotations

import collections
import threading
import zlib
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from readjax.envs.base import MOTION_FAILED
from readjax.envs.rocobench import codes
from readjax.envs.rocobench.arms import collision, ik, motion
from readjax.envs.rocobench.arms import scene as arm_scene_mod

if TYPE_CHECKING:
    from readjax.envs.rocobench.arms.task import TabletopTask

CODES = {motion.OUT_OF_REACH: codes.ARM_OUT_OF_REACH, motion.IK_FAILED: codes.ARM_IK_FAILED,
         motion.COLLISION: codes.ARM_COLLISION}
LEVEL = 0.01         # m: a carry whose target lies within this of the start in xy goes straight (no lift)


class ArmVerifier:
    """Plans a task's joint actions with its arms (see the module docstring)."""

    def __init__(self, env: TabletopTask, cache: int = 2048):
        self.env = env
        self.scene = arm_scene_mod.arm_scene(env)
        self.planner = motion.MotionPlanner(self.scene)
        self.space = self.planner.space
        self.grip = np.array([a.grip for a in self.scene.arms], float)    # grasp site - task end-effector point
        self.rest_q, self.rest_pose = self._rest(env.arm_rest())
        agents = env.agents
        self.weld_agent = np.array([agents.index(w.body) if w.body in agents else -1 for w in env.spec.welds])
        self.weld_obj = np.array([w.obj for w in env.spec.welds])
        self.weld_offset = np.array([w.offset for w in env.spec.welds], float)
        self.tool_weld = np.asarray(env.arm_tool_welds(), bool)
        self._info = jax.jit(self._rules_and_motion)
        self._lock = threading.Lock()           # the cache's and the idle planners'
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._idle = [self.planner]             # planners no thread is planning with
        self._cache_size = cache

    def _rest(self, points):
        """The arms' start configuration and each tool's rest pose: the arms' home pose, or the
        task's rest points (`env.arm_rest()`) reached pointing down from it (IK)."""
        q = self.planner.home()
        poses = [self.planner.tool_pose(q, a) for a in self.env.agents]
        if points is None:
            return q, poses
        self.planner.rng = np.random.default_rng(0)
        for i, (agent, p) in enumerate(zip(self.env.agents, points)):
            s = self.space.arm_slices[i]
            r = self.planner.solve_ik(i, q[s], np.asarray(p, float) + self.grip[i], poses[i][1])
            if not r.success:
                raise ValueError(f"{self.env.name}: {agent}'s arm cannot rest at {p} pointing down")
            q[s] = r.q
        return q, [self.planner.tool_pose(q, a) for a in self.env.agents]

    def _rules_and_motion(self, state, a):
        """The rules' codes, the scripted motion's points, what each agent puts its object on and
        how it carries it: one jitted call per plan."""
        sym = self.env.symbolic(state)
        return (self.env.check(sym, a), self.env.motion(sym, state, a), self.env.arm_put_on(sym, a),
                self.env.arm_carry(sym, a))

    # ---------------------------------------------------------------- targets
    def holding(self, state, planner: motion.MotionPlanner | None = None) -> collision.Holding:
        """What each arm holds at the start of a step (the active welds), the object hanging at its
        weld offset below the grasp site, as today's mocap end-effector carries it (`planner`'s
        kinematics, `self.planner` by default)."""
        sp = self.space
        q = np.asarray(state.arm_q, float)
        obj = np.asarray(state.qpos, float)
        p, R = (planner or self.planner).host.site_poses(q, obj)
        hold = collision.Holding.none(len(sp.agents))
        for k in np.nonzero(np.asarray(state.eq) & ~self.tool_weld)[0]:
            i, o = self.weld_agent[k], self.weld_obj[k]
            if i >= 0:
                hold.held[i] = o
                hold.rel[i] = collision.relative_pose(p[i], R[i], p[i] - self.grip[i] + self.weld_offset[k],
                                                      obj[7 * o + 3:7 * o + 7])
        return hold

    def riding(self, state) -> tuple[str, ...]:
        """The objects in a tool (Sweep's dustpan) at the start of a step."""
        return tuple(self.space.objects[o] for o in self.weld_obj[np.asarray(state.eq) & self.tool_weld])

    def action_plans(self, state, joint_action, planner: motion.MotionPlanner | None = None):
        """(plans, hold) of a joint action from `state`: {agent: [ArmPlan, ...]} for the acting
        agents (`plans`) and what each arm holds at the start (`holding`); None where there is
        nothing to plan (a rule fails: the rules speak first, as in RoCo; or every agent WAITs).
        The one path from a joint action to the arms' plans (the batched planner mirrors it);
        `planner` does the kinematics (`self.planner` by default)."""
        a = np.asarray(joint_action, np.int32)
        v, scripted, put_on, carry = jax.device_get(self._info(state, jnp.asarray(a)))
        if not ((np.asarray(v) == codes.OK).all() and (a != codes.WAIT).any()):
            return None
        hold = self.holding(state, planner)
        return self.plans(state, a, scripted, np.asarray(put_on), np.asarray(carry), hold, planner), hold

    def plans(self, state, a, scripted, put_on, carry, hold: collision.Holding,
              planner: motion.MotionPlanner | None = None) -> dict:
        """{agent: [ArmPlan, ...]} for the acting agents (see the module docstring), from the
        task's scripted motion `scripted` (`env.motion`), `put_on` and `carry`. The grasp site
        goes to the scripted motion's points plus the arm's grip offset (a tool's handle; zero for
        a gripper). `carry` (`env.arm_carry`): a SWEEP carries along the table, a DUMP turns the
        tool by `motion.DUMP_TILT` over its target before letting go. Objects riding in a tool
        (`riding`) may touch every arm and the carried object (they ride inside the tool, whose
        head only meets the arms)."""
        sp = self.space
        a = np.asarray(a)
        eq = np.asarray(state.eq)
        grasp, release = np.asarray(scripted.grasp), np.asarray(scripted.release)
        pick, place = np.asarray(scripted.pick, float) + self.grip, np.asarray(scripted.place, float) + self.grip
        p, R = (planner or self.planner).host.site_poses(np.asarray(state.arm_q, float), np.asarray(state.qpos, float))
        riding = self.riding(state)
        out = {}
        for i, agent in enumerate(self.env.agents):
            if a[i] == codes.WAIT:
                continue
            mine = self.weld_agent == i
            grasped = np.nonzero(mine & grasp & ~eq & ~self.tool_weld)[0]
            released = bool((mine & release).any())
            down = self.rest_pose[i][1]
            start, quat0 = p[i], ik.mat_to_quat(R[i], np)
            carrying = sp.objects[hold.held[i]] if hold.held[i] >= 0 else None
            ride = tuple((ag, o) for ag in self.env.agents for o in riding)   # every arm, in every plan
            plans = []
            if grasped.size:
                carrying = sp.objects[self.weld_obj[grasped[0]]]
                way = (motion.approach(start, pick[i], quat0, down) if np.linalg.norm(pick[i] - start) > 1e-3
                       else [(pick[i], down)])                      # already there (the broom at its cube)
                plans.append(motion.ArmPlan(way, grasp=carrying, allowed=((None, carrying),) + ride))
                start, quat0 = pick[i], down
            ride += tuple((carrying, o) for o in riding if carrying)
            dump = carry[i] == codes.ARM_DUMP
            if np.linalg.norm(place[i] - start) > 1e-3:
                lift = np.linalg.norm(place[i, :2] - start[:2]) > LEVEL and carry[i] != codes.ARM_SWEEP
                target = sp.objects[put_on[i]] if put_on[i] >= 0 else None
                allowed = ((carrying, target),) if carrying and target else ()
                plans.append(motion.ArmPlan(motion.approach(start, place[i], quat0, down, lift=lift), holds=carrying,
                                            release=released and not dump, allowed=allowed + ride))
                start, quat0 = place[i], down
            if dump:
                tilted = motion.tilt(down, motion.DUMP_TILT)
                plans.append(motion.ArmPlan([(start, motion.slerp(quat0, tilted, u)) for u in (1 / 3, 2 / 3, 1.0)],
                                            holds=carrying, release=released, allowed=ride))
                quat0 = tilted
            if released:
                rest_p, rest_quat = self.rest_pose[i]
                plans.append(motion.ArmPlan(motion.approach(start, rest_p, quat0, rest_quat, hover=0.0), allowed=ride))
            out[agent] = plans
        return out

    # ---------------------------------------------------------------- planning
    def plan(self, state, joint_action) -> motion.PlanResult | None:
        """The arms' plan of a joint action from `state`, or None where there is nothing to plan
        (a rule fails: the rules speak first, as in RoCo; or every agent WAITs)."""
        a = np.asarray(joint_action, np.int32)
        parts = [np.asarray(x) for x in (state.qpos, state.eq, state.mocap, state.arm_q)] + [a]
        key = b"".join(x.tobytes() for x in parts)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            planner = self._idle.pop() if self._idle else motion.MotionPlanner(self.scene)
        try:
            found, res = self.action_plans(state, a, planner), None
            if found is not None:
                plans, hold = found
                planner.rng = np.random.default_rng(zlib.crc32(key))
                res = planner.plan(np.asarray(state.arm_q, float), np.asarray(state.qpos, float), plans, hold)
        finally:
            with self._lock:
                self._idle.append(planner)
        with self._lock:
            self._cache[key] = res
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return res

    def codes(self, res: motion.PlanResult | None) -> np.ndarray:
        """(n_agents,) violation codes of a plan: every agent out of reach, the failing agent's for
        IK, every agent in a colliding pair for a collision (an object stands for the agent holding
        it)."""
        agents = self.env.agents
        out = np.zeros(len(agents), np.int32)
        if res is None or res.ok:
            return out
        code = CODES[res.code]
        if res.unreachable:
            out[[agents.index(a) for a, _ in res.unreachable]] = code
            return out
        if res.agent is not None:
            out[agents.index(res.agent)] = code
            return out
        hold = res.holdings[res.plan_index]
        for pair in res.pairs:
            for name in pair.split("-"):
                if name in agents:
                    out[agents.index(name)] = code
                elif name in self.space.objects:
                    holder = np.nonzero(hold.held == self.space.obj_index(name))[0]
                    out[holder] = code
        return out

    def feedback(self, state, joint_action, agents=None) -> list[str]:
        """RoCo's lines for a joint action whose motion fails (`MOTION_FAILED`, then the
        reach / IK / collision sentence), [] when it plans; with `agents`, only where the failure
        involves one of them."""
        res = self.plan(state, joint_action)
        if res is None or res.ok:
            return []
        if agents is not None and not self.codes(res)[list(agents)].any():
            return []
        return [MOTION_FAILED, res.text]
