"""The arms as the tabletop tasks' physical verification (`arms=True`; readjax/envs/rocobench/arms/
verify.py), with real C MuJoCo: Sort's expert step plans with the arms and leaves the symbolic
state exactly as without them; a rule-legal joint action whose motion collides gets RoCo's lines
and does not run; a Sort episode through RoCo's planning loop feeds that failure back in RoCo's
words and executes the legal re-plan; Sandwich's arm keeps a picked food across steps and puts it
down; Sweep's arms sweep with the broom and dump with the dustpan they hold, and a dustpan
lowered into the broom collides. Default tasks have no arm state and no arm feedback."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from readjax.envs.rocobench import base, sort
from readjax.envs.rocobench.arms import motion as M
from readjax.envs.base import MOTION_FAILED
from readjax.planning import episode, methods, prompts
from readjax.planning.llm.base import Completion

COLLIDE = "Collision detected: collided object pairs: Alice-Bob"


@pytest.fixture(scope="module")
def env():
    return readjax.envs.make("sort/sort1", arms=True)


@pytest.fixture(scope="module")
def start(env):
    """sort1, seed 0: blue_square on panel1, pink_polygon on panel3; the expert's joint action
    moves both to their targets in one step (Chad WAITs)."""
    s = env.reset(jax.random.key(0))
    a = np.asarray(jax.jit(env.expert)(s))
    assert [env.action_names()[int(x)] for x in a] == ["PICK blue_square PLACE panel2",
                                                       "PICK pink_polygon PLACE panel4", "WAIT"]
    return s, a


@pytest.fixture(scope="module")
def parked(env, start):
    """The same state with Bob's arm left 5 cm above blue_square's grasp point (where an earlier
    motion could have stopped it): Alice's PICK of blue_square then runs into Bob's gripper."""
    s, _ = start
    v = env.arms
    q = np.asarray(s.arm_q, float).copy()
    bob = v.space.arm_slices[1]
    obj = np.asarray(s.qpos, float)
    r = v.planner.solve_ik(1, q[bob], obj[:3] + [0.0, 0.0, sort.HOLD + 0.05], v.rest_pose[1][1])
    assert r.success
    q[bob] = r.q
    return s.replace(arm_q=jnp.asarray(q, jnp.float32))


def test_default_tasks_have_no_arms():
    env = readjax.envs.make("sort/sort1")
    s = env.reset(jax.random.key(0))
    assert not readjax.envs.checks_motion(env) and s.arm_q is None and len(jax.tree.leaves(s)) == 5
    assert env.motion_feedback(s, np.zeros(3, np.int32)) == []
    sweep = readjax.envs.make("sweep/Y1_G1")
    assert not readjax.envs.checks_motion(sweep) and sweep.reset(jax.random.key(0)).arm_q is None


def test_the_experts_step_plans_and_keeps_the_symbolic_step(env, start):
    s, a = start
    np.testing.assert_allclose(np.asarray(s.arm_q), env.arms.rest_q, atol=1e-6)
    assert env.motion_feedback(s, a) == []
    s2, r, done, info = env.step_host(s, a)
    plain = readjax.envs.make("sort/sort1")
    p2, pr, _, _ = plain.step_host(plain.reset(jax.random.key(0)), a)
    # The objects move by today's scripted motion: bit for bit what the task does without arms.
    np.testing.assert_array_equal(np.asarray(s2.qpos), np.asarray(p2.qpos))
    assert float(r) == float(pr) == 2.0 and bool(info["success"]) and (np.asarray(info["violations"]) == 0).all()
    # The arms moved (grasp, carry, release) and retreated: their tools are back at the rest poses.
    res = env.arms.plan(s, a)
    assert res.ok and [e for e in res.events if e] == [
        {"Alice": ("grasp", "blue_square"), "Bob": ("grasp", "pink_polygon")},
        {"Alice": ("release", "blue_square"), "Bob": ("release", "pink_polygon")}]
    np.testing.assert_allclose(np.asarray(s2.arm_q), res.path[-1], atol=1e-6)
    for i, agent in enumerate(env.agents):
        assert np.linalg.norm(env.arms.planner.tool_pose(np.asarray(s2.arm_q, float), agent)[0]
                              - env.arms.rest_pose[i][0]) < 0.011


def test_a_colliding_joint_action_gets_rocos_lines_and_does_not_run(env, start, parked):
    _, a = start
    joint = np.array([a[0], base.WAIT, base.WAIT], np.int32)      # Bob stays where he is
    assert env.motion_feedback(parked, joint) == [MOTION_FAILED, COLLIDE]
    assert env.motion_feedback(parked, joint, agents=[1]) == [MOTION_FAILED, COLLIDE]   # Bob is in the pair
    assert env.motion_feedback(parked, joint, agents=[2]) == []                         # Chad is not
    s2, r, _, info = env.step_host(parked, joint)
    assert np.asarray(info["violations"]).tolist() == [base.ARM_COLLISION, base.ARM_COLLISION, base.OK]
    assert float(r) == 0.0 and int(s2.time) == 1
    for x, y in zip(jax.tree.leaves(s2.replace(time=parked.time)), jax.tree.leaves(parked)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # Rules speak first (RoCo's order): a rule-breaking action is not planned at all.
    occupied = env.parse_action("PICK blue_square PLACE panel3")  # pink_polygon lies on panel3
    assert env.arms.plan(parked, np.array([occupied, base.WAIT, base.WAIT])) is None


class Scripted:
    """An LLM that gives its answers in order (RoCo's dialog: each answer EXECUTEs at once)."""
    name, simulated = "scripted", True

    def __init__(self, env, *joints):
        self.answers = ["Message: this plan.\nEXECUTE\n" + "\n".join(
            f"NAME {who} ACTION {env.action_names(i)[int(x)]}" for i, (who, x) in enumerate(zip(env.agents, j)))
            for j in joints]
        self.prompts = []

    def complete(self, messages, output=None, context=None):
        self.prompts.append(messages[-1]["content"])
        return Completion(self.answers[len(self.prompts) - 1])


def test_a_sort_episode_feeds_the_failed_motion_back_and_executes_the_replan(env, start, parked):
    _, a = start
    colliding = np.array([a[0], base.WAIT, base.WAIT], np.int32)
    llm = Scripted(env, colliding, a)
    ep = episode.run_episode(env, methods.make("roco", env, llm), seed=0, start=parked)
    assert ep["success"] and ep["es"] == 1 and ep["nq"] == 2
    step = ep["steps"][0]
    assert step["accepted"] and step["joint_action"] == a.tolist()
    expected = ("[Environment Feedback]:\n" + MOTION_FAILED + "\n" + prompts.plan_line(env, colliding) + "\n"
                + COLLIDE + "\nRe-plan: change the failing actions.")
    assert step["feedback"] == [expected]
    assert expected in llm.prompts[1]                               # the re-plan's prompt carries it


@pytest.mark.slow       # 6 s on the 2-core CPU: the full suite only
def test_sandwich_holds_a_picked_food_across_steps():
    env = readjax.envs.make("sandwich/recipe1", arms=True)
    expert = jax.jit(env.expert)
    s = env.reset(jax.random.key(0))
    a = expert(s)                                                   # one PICK each (the first layers)
    assert all(env.action_names(i)[int(x)].startswith("PICK") for i, x in enumerate(np.asarray(a)))
    s, _, _, info = env.step_host(s, a)
    assert (np.asarray(info["violations"]) == 0).all()
    hold = env.arms.holding(s)
    assert (hold.held >= 0).all()                                   # both arms hold their food
    a = expert(s)                                                   # Chad or Dave PUTs on the board
    res = env.arms.plan(s, a)
    assert res.ok, res.text
    assert (res.holdings[0].held == hold.held).all()                # the plan starts holding them
    putter = [i for i, x in enumerate(np.asarray(a)) if env.action_names(i)[int(x)].startswith("PUT")]
    assert len(putter) == 1 and res.events[0][env.agents[putter[0]]][0] == "release"
    s2, r, _, _ = env.step_host(s, a)
    assert float(r) == 1.0 and bool(np.asarray(env.symbolic(s2).on_board).any())


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_sweep_sweeps_and_dumps_with_the_tools_on_the_arms():
    """Y1_G1, seed 0: the expert's 5 steps (MOVE both tools, SWEEP; twice; DUMP) plan and run as
    without arms; the swept cube hangs from the broom during the SWEEP's carry, the DUMP turns the
    dustpan by DUMP_TILT; then the dustpan lowered onto the broom's head collides."""
    env = readjax.envs.make("sweep/Y1_G1", arms=True)
    plain = readjax.envs.make("sweep/Y1_G1")
    expert = jax.jit(env.expert)
    s = env.reset(jax.random.key(0))
    p = plain.reset(jax.random.key(0))
    v = env.arms
    for t in range(5):
        a = expert(s)
        res = v.plan(s, a)
        assert res.ok, res.text
        verbs = [env.action_names()[int(x)].split()[0] for x in np.asarray(a)]
        if verbs[1] == "SWEEP":
            cube = env.action_names()[int(a[1])].split()[1]
            assert res.events[0] == {"Bob": ("grasp", cube)} and res.events[1] == {"Bob": ("release", cube)}
            assert res.holdings[1].held[1] == env.object_names.index(cube)
        if verbs[0] == "DUMP":
            quat = v.planner.tool_pose(res.waypoints_q[1][-1], "Alice")[1]
            np.testing.assert_allclose(2 * np.arccos(min(1.0, abs(float(quat @ v.rest_pose[0][1])))), M.DUMP_TILT,
                                       atol=0.02)
        s, r, done, info = env.step_host(s, a)
        p, pr, _, _ = plain.step_host(p, a)
        np.testing.assert_array_equal(np.asarray(s.qpos), np.asarray(p.qpos))
        assert float(r) == float(pr) and (np.asarray(info["violations"]) == 0).all()
    assert bool(info["success"]) and t == 4
    # Bob's broom head parked in the dustpan's place at the first target (7 mm into its floor, 1 mm
    # above the table): Alice's MOVE there collides.
    s = env.reset(jax.random.key(0))
    a = np.asarray(expert(s)).copy()                               # both MOVE to the first target
    pan_at = np.asarray(jax.jit(env.motion)(env.symbolic(s), s, a).pick)[0]
    q = np.asarray(s.arm_q, float).copy()
    bob = v.space.arm_slices[1]
    r = v.planner.solve_ik(1, q[bob], pan_at + v.grip[1] + [0.0, 0.0, 0.037], v.rest_pose[1][1])   # head 7 mm into the pan
    assert r.success
    q[bob] = r.q
    parked = s.replace(arm_q=jnp.asarray(q, jnp.float32))
    a[1] = base.WAIT
    assert env.motion_feedback(parked, a) == [MOTION_FAILED, COLLIDE]


def test_images_show_the_arms_at_arm_q_and_along_their_path(env, start):
    """A task with arms is drawn with its arms (the mocap stand-ins hidden): at the state's arm_q,
    and mid-step along the planned path, as many images as the physics substeps would give."""
    from readjax.envs.rocobench import physics
    from readjax.envs.rocobench.render import RenderUnavailable
    s, a = start
    plain = readjax.envs.make("sort/sort1")
    try:
        with_arms, without = env.render(s), plain.render(plain.reset(jax.random.key(0)))
    except RenderUnavailable as e:
        pytest.skip(str(e))
    assert with_arms.shape == without.shape and (with_arms != without).mean() > 0.05
    path = env.arms.plan(s, a).path
    moved = s.replace(arm_q=jnp.asarray(path[len(path) // 2], jnp.float32))
    assert (env.render(moved) != with_arms).any()
    frames = []
    s2, *_ = env.step_host(s, a, frames=frames, frame_every=6)
    assert len(frames) == -(-physics.SUBSTEPS // 6)
    assert (frames[0] != frames[len(frames) // 2]).any()
    # The path ends where the new state's arms are (arm_q is float32: a few edge pixels differ).
    assert (frames[-1] != env.render(s2)).any(-1).mean() < 0.002


@pytest.mark.slow       # a task with arms built and drawn
def test_what_drawing_keeps_lives_and_dies_with_its_task():
    """The renderers (one per task or arms verifier and image size) are reused by a second image,
    and once the tasks that drew are gone no renderer of theirs is left (none kept for the process)."""
    import gc
    import weakref

    import mujoco
    from readjax.envs.rocobench.render import RenderUnavailable
    live = lambda: sum(isinstance(o, mujoco.Renderer) for o in gc.get_objects())
    gc.collect()
    before = live()
    armed, plain = readjax.envs.make("sort/sort1", arms=True), readjax.envs.make("sort/sort1")
    try:
        first, second = armed.render(armed.reset(jax.random.key(0))), plain.render(plain.reset(jax.random.key(0)))
    except RenderUnavailable as e:
        pytest.skip(str(e))
    assert live() == before + 2
    assert np.array_equal(armed.render(armed.reset(jax.random.key(0))), first) and live() == before + 2
    gone = [weakref.ref(armed), weakref.ref(armed.arms), weakref.ref(plain)]
    del armed, plain
    gc.collect()
    assert [r() is None for r in gone] == [True] * len(gone)
    assert live() == before


@pytest.mark.slow       # 8 s on the 2-core CPU: the full suite only
def test_concurrent_plans_of_one_task_run_at_once_and_plan_as_one_at_a_time(env, start, parked):
    """Two threads planning with one task's verifier at once (each with a planner of its own: the
    verifier's, and one built for the second) plan what one thread alone plans: the
    expert's joint action from the start (it plans), and Alice's PICK alone from the parked state
    (it collides with Bob's arm)."""
    import threading

    s, a = start
    fresh = readjax.envs.make("sort/sort1", arms=True)
    gate, out = threading.Barrier(2), {}

    cases = {"start": (s, a), "parked": (parked, np.array([a[0], base.WAIT, base.WAIT], np.int32))}

    def run(name):
        gate.wait()
        out[name] = fresh.arms.plan(*cases[name])

    threads = [threading.Thread(target=run, args=(n,)) for n in cases]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for name, case in cases.items():
        alone = env.arms.plan(*case)
        assert out[name].code == alone.code and out[name].text == alone.text
        np.testing.assert_array_equal(out[name].path, alone.path)
    assert out["start"].ok and not out["parked"].ok
