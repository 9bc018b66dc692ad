"""Motions that can fail (readjax/envs/rocobench/arms/motion.py, collision.py):
RoCo's waypoints with IK at each and a collision-free joint path for a reachable pick-and-place,
RoCo's sentences for out of reach, IK failed and two arms moved through each other (checked in
RoCo's order), a via-configuration rescuing a straight segment that collides, an IK solution
whose configuration collides giving way to another restart's (RoCo's IK) and the collision
reported when all collide, the kinematic execution putting the object where planned, and host
(C MuJoCo) vs MJX collision checks on one batch of configurations. One MJX function is compiled
(the checker, batch 64)."""

import jax
import numpy as np
import pytest

import readjax.envs
from readjax.envs.rocobench import sort, sweep
from readjax.envs.rocobench.arms import collision as C
from readjax.envs.rocobench.arms import motion as M
from readjax.envs.rocobench.arms import scene as arm_scene


@pytest.fixture(scope="module")
def world():
    env = readjax.envs.make("sort/sort1")
    sc = arm_scene.arm_scene(env)
    planner = M.MotionPlanner(sc, seed=0)
    obj = np.asarray(env.reset(jax.random.key(0)).qpos, float)
    return env, sc, planner, obj


@pytest.fixture(scope="module")
def armed():
    return readjax.envs.make("sort/sort1", arms=True)


def _joint(env, **actions):
    """The joint action of `env` where the named agents do their action texts and the others WAIT."""
    a = np.zeros(len(env.agents), np.int32)
    for agent, text in actions.items():
        a[env.agents.index(agent)] = env.parse_action(text)
    return a


def _pick_place(armed, agent="Alice", cube=0, panel=0):
    """`agent`'s PICK cube PLACE panel from the start, the others WAITing, turned into plans by the
    task's own path (`ArmVerifier.action_plans`)."""
    s = armed.reset(jax.random.key(0))
    plans, hold = armed.arms.action_plans(s, _joint(armed, **{agent: f"PICK {sort.CUBES[cube]} PLACE {sort.PANELS[panel]}"}))
    obj = np.asarray(s.qpos, float)
    grasp = obj[7 * cube:7 * cube + 3] + [0.0, 0.0, sort.HOLD]
    put = np.array([sort.PANEL_X[panel], sort.PANEL_Y, sort.CUBE_HALF + sort.HOLD + 0.006])
    return np.asarray(s.arm_q, float), plans, hold, grasp, put


@pytest.fixture(scope="module")
def picked(world, armed):
    env, sc, planner, obj = world
    q0, plans, hold, grasp, put = _pick_place(armed)
    return q0, plans, grasp, put, planner.plan(q0, obj, plans, hold)


def test_reachable_pick_place_gives_waypoints_ik_and_a_free_path(world, picked):
    env, sc, planner, obj = world
    q0, plans, grasp, put, res = picked
    assert res.ok and res.text == "" and res.code == M.OK, res.text
    # RoCo's waypoints: up to the lift height, across, the hover 0.1 m above, the target; then
    # carrying to the panel, and back to the rest pose after the release.
    pick = [p for p, _ in plans["Alice"][0].poses]
    assert list(plans) == ["Alice"] and len(plans["Alice"]) == 3
    np.testing.assert_allclose(pick[-1], grasp, atol=1e-6)
    np.testing.assert_allclose(pick[-2], grasp + [0, 0, M.HOVER], atol=1e-6)
    assert all(p[2] >= M.LIFT_Z - 1e-9 for p in pick[:-2])
    np.testing.assert_allclose(plans["Alice"][1].poses[-1][0], put, atol=1e-6)
    np.testing.assert_allclose(plans["Alice"][2].poses[-1][0], planner.tool_pose(q0, "Alice")[0], atol=1e-6)
    # IK at every waypoint: the solutions put the grasp site on the targets (C MuJoCo FK).
    for k, Qk in enumerate(res.waypoints_q):
        for w, (p, quat) in enumerate(plans["Alice"][k].poses):
            site, _ = planner.tool_pose(Qk[w + 1], "Alice")
            assert np.linalg.norm(site - p) < 0.011
    assert not np.allclose(res.waypoints_q[0][-1], q0)
    for s in planner.space.arm_slices[1:]:                 # Bob and Chad stay at home
        assert np.allclose(res.path[:, s], q0[s][None])
    # The dense path is collision-free, the cube held (it may touch Alice's gripper only).
    assert res.events == [{"Alice": ("grasp", "blue_square")}, {"Alice": ("release", "blue_square")}, {}]
    assert len(res.path) > 8 * len(plans["Alice"][0].poses)
    for q, k in zip(res.path, res.path_plan):
        hold = res.holdings[max(k, 0)]
        assert not planner.host.check(q, obj, hold).any()
    # Executed kinematically: the cube ends on panel1, where planned.
    qpos = M.execute_kinematic(planner.space, res, obj)
    final = qpos[0:3]
    np.testing.assert_allclose(final[:2], res.object_final["blue_square"][:2], atol=2e-3)
    np.testing.assert_allclose(final[:2], put[:2], atol=2e-3)
    assert abs(final[2] - sort.CUBE_HALF) < 3e-3
    sym = env.symbolic(env.reset(jax.random.key(0)).replace(qpos=jax.numpy.asarray(qpos[:obj.size], jax.numpy.float32)))
    assert int(sym.panel[0]) == 0


def test_out_of_reach_is_reported_first(world):
    env, sc, planner, obj = world
    q0 = planner.home()
    pa, qa = planner.tool_pose(q0, "Alice")
    pc, qc = planner.tool_pose(q0, "Chad")
    far = np.array([0.9, -1.2, 0.1])                        # 1.75 m across the table from Chad
    stretch = _stretch_target(sc, planner)
    plans = {"Alice": [M.ArmPlan([(stretch, qa)])], "Chad": [M.ArmPlan(M.approach(pc, far, qc, qc))]}
    res = planner.plan(q0, obj, plans)                      # Alice's IK would fail: reach comes first
    assert res.code == M.OUT_OF_REACH and res.agent == "Chad"
    assert res.text == "Reachability failed: Out of reach: Chad (0.90, -1.20, 0.10)"


def test_every_agent_out_of_reach_is_named(world):
    """RoCo lists each robot whose target is out of reach, in the agents' order, and both get the
    ARM_OUT_OF_REACH code."""
    env, sc, planner, obj = world
    q0 = planner.home()
    pa, qa = planner.tool_pose(q0, "Alice")
    pc, qc = planner.tool_pose(q0, "Chad")
    plans = {"Chad": [M.ArmPlan(M.approach(pc, np.array([0.9, -1.2, 0.1]), qc, qc))],
             "Alice": [M.ArmPlan([(np.array([-0.7, 2.5, 0.1]), qa)])]}
    res = planner.plan(q0, obj, plans)
    assert res.code == M.OUT_OF_REACH and [a for a, _ in res.unreachable] == ["Alice", "Chad"]
    assert res.text == ("Reachability failed: Out of reach: Alice (-0.70, 2.50, 0.10), "
                        "Chad (0.90, -1.20, 0.10)")
    from types import SimpleNamespace
    from readjax.envs.rocobench import base
    from readjax.envs.rocobench.arms.verify import ArmVerifier
    codes = ArmVerifier.codes(SimpleNamespace(env=SimpleNamespace(agents=planner.agents)), res)
    assert list(codes) == [base.ARM_OUT_OF_REACH if a in ("Alice", "Chad") else 0 for a in planner.agents]


def _stretch_target(sc, planner):
    """Inside Alice's reach sphere (the reach check passes) but at 95% of the radius, straight out
    at shoulder height, with the tool pointing down: no configuration reaches it."""
    arm, reach = sc.arm("Alice"), planner.reach[0]
    p = np.array([arm.pos[0], reach.shoulder[1] - 0.95 * reach.radius, reach.shoulder[2]])
    assert bool(reach.ok(p, np))
    return p


def test_unreachable_orientation_is_ik_failed(world):
    env, sc, planner, obj = world
    q0 = planner.home()
    _, qa = planner.tool_pose(q0, "Alice")
    p = _stretch_target(sc, planner)
    res = planner.plan(q0, obj, {"Alice": [M.ArmPlan([(p, qa)])]})
    assert res.code == M.IK_FAILED and res.agent == "Alice"
    assert res.text == f"IK failed: on Alice ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"


def test_two_arms_moved_through_each_other_collide(world):
    env, sc, planner, obj = world
    q0 = planner.home()
    pa, qa = planner.tool_pose(q0, "Alice")
    pb, qb = planner.tool_pose(q0, "Bob")
    # Alice reaches over to Bob's side of the panels and Bob over to Alice's: the arms cross.
    plans = {"Alice": [M.ArmPlan(M.approach(pa, [0.2, -0.05, 0.05], qa, qa))],
             "Bob": [M.ArmPlan(M.approach(pb, [-0.3, 0.15, 0.05], qb, qb))]}
    res = planner.plan(q0, obj, plans)
    assert res.code == M.COLLISION and res.pairs == ("Alice-Bob",)
    assert res.text == "Collision detected: collided object pairs: Alice-Bob"


@pytest.fixture(scope="module")
def blocked(world):
    """Bob's tool held up at (-0.2, 0.2, 0.26), in front of Alice's; Alice slides 0.7 m along x
    with her arm as it is: the straight segment sweeps her gripper through Bob's."""
    env, sc, planner, obj = world
    sp = planner.space
    q0 = planner.home()
    _, qb = planner.tool_pose(q0, "Bob")
    r = planner.solve_ik(1, q0[sp.arm_slices[1]], np.array([-0.2, 0.2, 0.26]), qb)
    assert r.success
    qa = q0.copy()
    qa[sp.arm_slices[1]] = r.q
    qz = qa.copy()
    qz[sp.arm_slices[0].start] += 0.7
    return qa, qz


@pytest.fixture(scope="module")
def mjx_checker(world):
    return C.MjxChecker(world[2].space)


@pytest.mark.slow       # 22 s on the 2-core CPU: the full suite only
def test_a_via_configuration_rescues_a_colliding_segment(world, blocked, mjx_checker):
    env, sc, planner, obj = world
    sp, host = planner.space, planner.host
    qa, qz = blocked
    hold, allowed = C.Holding.none(3), np.zeros((sp.L, sp.L), bool)
    assert not host.check(qa, obj, hold).any() and not host.check(qz, obj, hold).any()
    M_straight, _ = planner.check_segment(qa, qz, obj, hold, allowed)
    assert sp.pair_names(M_straight) == ["Alice-Bob"]
    planner.rng = np.random.default_rng(1)
    via, n = planner.via_search(qa, qz, obj, hold, allowed, moving=[True, False, False])
    assert via is not None and n <= 2 * planner.samples * planner.n_vias
    for a, b in ((qa, via), (via, qz)):                     # both halves are free, densely
        for u in np.linspace(0, 1, 4 * planner.samples):
            assert not host.check(a + (b - a) * u, obj, hold).any()
    # The same search on MJX: the 64 vias' 1,536 configurations checked vmapped.
    planner.checker = mjx_checker
    try:
        planner.rng = np.random.default_rng(2)
        via, n = planner.via_search(qa, qz, obj, hold, allowed, moving=[True, False, False])
    finally:
        planner.checker = host
    assert via is not None and n == 2 * planner.samples * planner.n_vias
    for a, b in ((qa, via), (via, qz)):
        assert not host.check_batch(a + (b - a) * np.linspace(0, 1, 24)[:, None], obj, hold).any()
    # The planner does it by itself: Alice's target 0.7 m along x, a straight move (no lift).
    pa, quat = planner.tool_pose(qa, "Alice")
    plans = {"Alice": [M.ArmPlan([(pa + [0.7, 0.0, 0.0], quat)])]}
    res = planner.plan(qa, obj, plans)
    assert res.ok and res.vias == 1, res.text
    assert not any(host.check(q, obj, hold).any() for q in res.path)


@pytest.mark.slow       # 20 s alone on the 2-core CPU (the MJX collision check's compile): the full suite only
def test_host_and_mjx_collision_checks_agree(world, picked, blocked, mjx_checker):
    """Two batches: the pick-and-place path (the cube held), and the blocked straight segment,
    configurations around home perturbed by 0.3 rad (some touching) and a gripper in the table."""
    env, sc, planner, obj = world
    sp = planner.space
    q0, plans, grasp, put, res = picked
    qa, qz = blocked
    rng = np.random.default_rng(0)
    rows = res.path[np.linspace(0, len(res.path) - 1, 24).astype(int)]
    # The arm-table rule: Alice's gripper pushed 3 cm into the table top (IK knows no table).
    _, quat = planner.tool_pose(q0, "Alice")
    r = planner.ik[0].solve(np.random.default_rng(0), q0[sp.arm_slices[0]], np.array([-0.5, 0.1, -0.03]), quat)
    assert r.success
    under = q0.copy()
    under[sp.arm_slices[0]] = r.q
    seg = qa[None] + (qz - qa)[None] * np.linspace(0, 1, 16)[:, None]
    near = np.clip(q0[None] + rng.normal(0, 0.3, (24, sp.nq_arms)), sp.lo, sp.hi)
    hold = res.holdings[1]                                   # Alice holds blue_square
    for Q, h in ((rows, hold), (np.concatenate([seg, near, under[None]]), C.Holding.none(3))):
        a = planner.host.check_batch(Q, obj, h)
        b = mjx_checker.check_batch(Q, obj, h)
        same = (a == b).all(axis=(1, 2))
        # MJX's capsule-box test misses a rare deep self-contact (docs/arms-motion.md): ~1 in 1,000.
        assert same.mean() >= 0.95, [(sp.pair_names(x), sp.pair_names(y)) for x, y, s in zip(a, b, same) if not s]
        assert a.any(axis=(1, 2)).sum() >= (2 if Q is not rows else 0)
    assert sp.pair_names(a[-1]) == sp.pair_names(b[-1]) == ["Alice-table"]


def test_action_plans_follow_roco(armed):
    """The task's path from a joint action to plans (`ArmVerifier.action_plans`): Sort's PICK ...
    PLACE is 3 plans (grasp, carry, back to rest), Sweep's SWEEP 3 (grasp, along the table, rest),
    DUMP 3 (over the bin, the turn by DUMP_TILT in place, rest); a WAIT plans nothing, and a joint
    action the rules refuse has no plans. Waypoints lift to LIFT_Z (RoCo's z = 0.3) when lower and
    hover 0.1 m above the target."""
    s = armed.reset(jax.random.key(0))
    expert = np.asarray(armed.expert(s))
    plans, _ = armed.arms.action_plans(s, expert)
    acting = [agent for agent, x in zip(armed.agents, expert) if x != 0]
    assert acting and list(plans) == acting and all(len(p) == 3 for p in plans.values())
    assert armed.arms.action_plans(s, _joint(armed)) is None                         # all WAIT
    twice = _joint(armed, Alice="PICK blue_square PLACE panel1", Bob="PICK blue_square PLACE panel3")
    assert (np.asarray(armed.verify(s, twice)) != 0).any()
    assert armed.arms.action_plans(s, twice) is None                                 # the rules refuse it
    env = readjax.envs.make("sweep/Y1_G1", arms=True)
    s = env.reset(jax.random.key(0))
    n, k = env.n_cubes, 0
    bottom = np.asarray(env.object_xyz(s))[k] - [0, 0, sweep.CUBE + 0.0005]
    at_cube = s.replace(mocap=jax.numpy.asarray(np.stack([bottom + sweep.PAN_AT, bottom + sweep.BROOM_AT]), jax.numpy.float32))
    cube = env.object_names[k]
    plans, _ = env.arms.action_plans(at_cube, _joint(env, Bob=f"SWEEP {cube}"))
    assert list(plans) == ["Bob"] and len(plans["Bob"]) == 3
    start, along = plans["Bob"][0].poses[-1][0], np.array([p for p, _ in plans["Bob"][1].poses])
    u = (np.arange(len(along)) + 1.0) / len(along)                                   # a straight line, no lift
    np.testing.assert_allclose(along, start + (along[-1] - start) * u[:, None], atol=1e-9)
    in_pan = s.replace(eq=s.eq.at[n + k].set(True))
    plans, _ = env.arms.action_plans(in_pan, _joint(env, Alice="DUMP"))
    over, turn, rest = plans["Alice"]
    assert len(plans) == 1 and all(np.allclose(p, over.poses[-1][0]) for p, _ in turn.poses)
    angle = 2 * np.arccos(abs(np.dot(turn.poses[-1][1], over.poses[-1][1])))
    assert abs(angle - M.DUMP_TILT) < 1e-6
    np.testing.assert_allclose(rest.poses[-1][0], env.arms.rest_pose[0][0], atol=1e-6)
    down = np.array([0.0, 1.0, 0.0, 0.0])
    start, target = np.array([0.0, -0.2, 0.05]), np.array([0.4, 0.1, 0.03])
    way = M.approach(start, target, down, down)
    assert way[0][0][2] == M.LIFT_Z and np.allclose(way[-2][0], target + [0, 0, M.HOVER])
    assert M.LIFT_Z == pytest.approx(0.15)


def _first_ik_only(planner, mp):
    """The planner before IK retried colliding solutions: the first IK solution, free or not."""
    solve = planner.solve_ik
    mp.setattr(planner, "solve_ik", lambda i, seed_q, xyz, quat, collides=None: solve(i, seed_q, xyz, quat))


def test_a_colliding_ik_solution_gives_way_to_a_free_restart(world, monkeypatch):
    """RoCo counts an IK solution only when the configuration is collision-free. pink_polygon is
    put (in the air) on Alice's elbow (link3) as the nearest IK solution of a low point in front
    of her has it: that solution collides, so planning with it fails with COLLISION (the end
    configuration collides, no via helps); another restart's solution, elbow elsewhere, plans."""
    env, sc, planner, obj = world
    sp, host, none = planner.space, planner.host, C.Holding.none(3)
    s = sp.arm_slices[0]
    q0 = planner.home()
    _, quat = planner.tool_pose(q0, "Alice")
    target = np.array([-0.47, 0.01, 0.08])
    # The first choice is HostIK's: the seeded run here; solve_each's nearest success is solve_from's.
    planner.rng = np.random.default_rng(0)
    r = planner.solve_ik(0, q0[s], target, quat)
    assert r.success and r.restart == 0
    starts = planner.ik[0].starts(np.random.default_rng(0), q0[s], target)
    each = planner.ik[0].solve_each(starts, target, quat)
    best = planner.ik[0].solve_from(starts, target, quat)
    ok = [e for e in each if e.success]
    assert len(ok) >= 2 and [e.restart for e in each] == list(range(len(starts)))
    assert np.array_equal(min(ok, key=lambda e: np.linalg.norm(e.q - q0[s])).q, best.q)
    nearest = q0.copy()
    nearest[s] = r.q
    blocked = obj.copy()
    blocked[7:10] = host.place(nearest, obj, none).xpos[sc.model.body("Alice/link3").id]
    assert not host.check(q0, blocked, none).any()
    assert sp.pair_names(host.check(nearest, blocked, none)) == ["Alice-pink_polygon"]
    plans = {"Alice": [M.ArmPlan([(target, quat)])]}
    with monkeypatch.context() as mp:
        _first_ik_only(planner, mp)
        planner.rng = np.random.default_rng(0)
        before = planner.plan(q0, blocked, plans)
    assert before.code == M.COLLISION and before.ik_checked == 0
    assert before.text == "Collision detected: collided object pairs: Alice-pink_polygon"
    planner.rng = np.random.default_rng(0)
    res = planner.plan(q0, blocked, plans)
    assert res.ok, res.text
    assert res.ik_checked >= 2                       # the nearest solution and at least one more
    end = res.waypoints_q[0][-1]
    assert not host.check(end, blocked, none).any()
    assert np.linalg.norm(end[s] - r.q) > 0.1        # another IK solution, not the nearest
    assert np.linalg.norm(planner.tool_pose(end, "Alice")[0] - target) < 0.011
    assert not any(host.check(q, blocked, none).any() for q in res.path)


def test_when_every_ik_solution_collides_the_collision_is_reported(world, monkeypatch):
    """Bob's tool held at the point Alice is sent to: every IK solution of Alice's collides with
    him. The planner tries them all (the seeded run, the restarts, one more batch) and then keeps
    its first choice: COLLISION with RoCo's sentence, the same colliding configuration as without
    the retries."""
    env, sc, planner, obj = world
    sp, host = planner.space, planner.host
    q0 = planner.home()
    _, qa = planner.tool_pose(q0, "Alice")
    _, qb = planner.tool_pose(q0, "Bob")
    target = np.array([-0.3, 0.15, 0.2])
    r = planner.solve_ik(1, q0[sp.arm_slices[1]], target, qb)
    assert r.success
    q = q0.copy()
    q[sp.arm_slices[1]] = r.q
    assert not host.check(q, obj, C.Holding.none(3)).any()
    plans = {"Alice": [M.ArmPlan([(target, qa)])]}
    with monkeypatch.context() as mp:
        _first_ik_only(planner, mp)
        planner.rng = np.random.default_rng(0)
        before = planner.plan(q, obj, plans)
    planner.rng = np.random.default_rng(0)
    res = planner.plan(q, obj, plans)
    assert res.code == before.code == M.COLLISION
    assert res.text == before.text == "Collision detected: collided object pairs: Alice-Bob"
    assert np.array_equal(res.collision_q, before.collision_q)
    assert res.ik_checked > planner.ik[0].cfg.restarts   # more than the seed and one batch can give: the extra batch ran
