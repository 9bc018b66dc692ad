"""The jitted, batched arm planner (readjax/envs/rocobench/arms/batched.py) through the jitted step
of tasks with arms, against the host planner and `step_host` (C MuJoCo): the expert's joint
actions plan and step as on the host, a parked broom makes Alice's MOVE collide, foods moved out of
Chad's and Dave's reach fail the reach check for both, and every lane of a vmapped batch gets its
own state's result. One `ik.jit(jax.vmap(env.step))` at batch 2 per family (compiled once, module scope)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from readjax.envs.rocobench import base
from readjax.envs.rocobench.arms import collision, ik, motion
from readjax.envs.rocobench.arms.batched import IDENTITY, cond_any, cond_some

QPOS_TOL = 0.02      # m / quaternion units: MJX float32 physics against C MuJoCo float64 (test_rocobench's)
ARM_Q_TOL = 1e-3     # rad / m: the jitted plan's end against the host's (float32 IK; sort1 seed 0: 4e-7)
FIELDS = ("panel", "held", "in_pan", "in_bin", "on_table", "alice_at", "bob_at", "held_by", "on_board",
          "covered", "level", "prefix")


class Family:
    """A task with arms, its jitted functions and the vmapped jitted step at batch 2."""

    def __init__(self, name):
        self.env = env = readjax.envs.make(name, arms=True)
        self.expert, self.sym = jax.jit(env.expert), jax.jit(env.symbolic)
        self.step = ik.jit(jax.vmap(env.step))

    def both(self, states, actions):
        """The jitted batch step and step_host of each lane, from the same states."""
        batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
        out = self.step(batch, jnp.asarray(np.stack(actions), jnp.int32))
        lanes = [jax.tree.map(lambda x: x[i], out) for i in range(len(states))]
        return lanes, [self.env.step_host(s, a) for s, a in zip(states, actions)]

    def assert_same(self, jit_out, host_out, what):
        (s_j, r_j, d_j, info_j), (s_h, r_h, d_h, info_h) = jit_out, host_out
        np.testing.assert_array_equal(np.asarray(info_j["violations"]), np.asarray(info_h["violations"]), err_msg=what)
        sym_j, sym_h = jax.device_get(self.sym(s_j)), jax.device_get(self.sym(s_h))
        for f in FIELDS:
            if hasattr(sym_h, f):
                np.testing.assert_array_equal(getattr(sym_j, f), getattr(sym_h, f), err_msg=f"{what} {f}")
        assert float(r_j) == float(r_h) and bool(d_j) == bool(d_h) and int(s_j.time) == int(s_h.time), what
        np.testing.assert_allclose(np.asarray(s_j.qpos), np.asarray(s_h.qpos), atol=QPOS_TOL, err_msg=what)
        np.testing.assert_allclose(np.asarray(s_j.arm_q), np.asarray(s_h.arm_q), atol=ARM_Q_TOL, err_msg=what)


@pytest.fixture(scope="module")
def sort():
    return Family("sort/sort1")


@pytest.fixture(scope="module")
def sandwich():
    return Family("sandwich/recipe1")


@pytest.fixture(scope="module")
def sweep():
    return Family("sweep/Y1_G1")


def run_expert(fam, seeds=(0, 1)):
    """Two expert episodes in lockstep, each step from the host's state: every lane's jitted step
    equals step_host's. Returns the number of accepted non-WAIT joint actions compared."""
    env = fam.env
    states = [env.reset(jax.random.key(s)) for s in seeds]
    live = [True] * len(states)
    compared = 0
    for t in range(env.params.horizon):
        actions = [np.asarray(fam.expert(s)) for s in states]
        jit_out, host_out = fam.both(states, actions)
        for i, (j, h) in enumerate(zip(jit_out, host_out)):
            if live[i]:
                assert (np.asarray(h[3]["violations"]) == 0).all()          # the host plans the expert
                fam.assert_same(j, h, f"{env.name} seed {seeds[i]} step {t}")
                compared += int((actions[i] != base.WAIT).any())
                live[i] = not bool(h[2])
        states = [h[0] for h in host_out]
        if not any(live):
            return compared
    raise AssertionError(f"{env.name}: the expert did not finish within the horizon")


@pytest.mark.slow       # the arm planner's compile (minutes cold)
def test_sort_expert_steps_as_on_the_host(sort):
    assert run_expert(sort) >= 2


@pytest.mark.slow       # the arm planner's compile (minutes cold)
def test_sandwich_expert_steps_as_on_the_host(sandwich):
    assert run_expert(sandwich) >= 8


@pytest.mark.slow       # the arm planner's compile (minutes cold)
def test_sweep_expert_steps_as_on_the_host(sweep):
    assert run_expert(sweep) >= 8


@pytest.mark.slow       # the arm planner's compile (minutes cold)
def test_parked_broom_collides_in_its_lane_only(sweep):
    """tests/test_arm_feedback.py's case: Bob's broom head parked in the dustpan's place at the first
    target; Alice's MOVE there collides (Alice-Bob), in a batch beside the expert's start state."""
    env = sweep.env
    v = env.arms
    s = env.reset(jax.random.key(0))
    a = np.asarray(sweep.expert(s)).copy()                           # both MOVE to the first target
    pan_at = np.asarray(jax.jit(env.motion)(env.symbolic(s), s, a).pick)[0]
    q = np.asarray(s.arm_q, float).copy()
    bob = v.space.arm_slices[1]
    r = v.planner.solve_ik(1, q[bob], pan_at + v.grip[1] + [0.0, 0.0, 0.037], v.rest_pose[1][1])
    assert r.success
    q[bob] = r.q
    parked = s.replace(arm_q=jnp.asarray(q, jnp.float32))
    alone = np.array([a[0], base.WAIT], np.int32)
    assert v.plan(parked, alone).pairs == ("Alice-Bob",)              # the host planner's verdict
    (j_parked, j_start), (h_parked, h_start) = sweep.both([parked, s], [alone, a])
    assert np.asarray(j_parked[3]["violations"]).tolist() == [base.ARM_COLLISION, base.ARM_COLLISION]
    sweep.assert_same(j_parked, h_parked, "parked")
    for x, y in zip(jax.tree.leaves(j_parked[0].replace(time=parked.time)), jax.tree.leaves(parked)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))  # nothing ran
    sweep.assert_same(j_start, h_start, "start")
    assert np.abs(np.asarray(j_start[0].arm_q) - np.asarray(s.arm_q)).max() > 0.05   # its arms moved


@pytest.mark.slow       # the arm planner's compile (minutes cold)
def test_foods_out_of_reach_fail_the_reach_check_in_their_lane_only(sandwich):
    """The foods Chad and Dave may PICK by the rules (each on his side) moved 2.8 m out along x:
    beyond their slides and reach, so the plan is `Out of reach` for both (RoCo names every robot
    out of reach) and nothing runs; the other lane plans."""
    env = sandwich.env
    s = env.reset(jax.random.key(0))
    a = np.asarray(sandwich.expert(s))
    qpos = np.asarray(s.qpos).copy()
    for i in range(2):
        pick = env.action_names(i)[int(a[i])]
        assert pick.startswith("PICK")
        f = env.object_names.index(pick.split()[1])
        qpos[7 * f] = 2.8 * np.sign(qpos[7 * f])
    far = s.replace(qpos=jnp.asarray(qpos))
    assert (np.asarray(jax.jit(env.verify)(far, a)) == base.OK).all()      # the rules let it pass
    res = env.arms.plan(far, a)                                            # the host planner's verdict
    assert res.code == motion.OUT_OF_REACH and [ag for ag, _ in res.unreachable] == ["Chad", "Dave"]
    (j_far, j_start), (h_far, h_start) = sandwich.both([far, s], [a, a])
    assert np.asarray(j_far[3]["violations"]).tolist() == [base.ARM_OUT_OF_REACH, base.ARM_OUT_OF_REACH]
    sandwich.assert_same(j_far, h_far, "far")
    np.testing.assert_array_equal(np.asarray(j_far[0].qpos), qpos)
    sandwich.assert_same(j_start, h_start, "start")
    assert (np.asarray(j_start[3]["violations"]) == 0).all()


@pytest.mark.slow       # the arm planner's compile (minutes cold)
def test_the_jitted_ik_passes_over_a_colliding_solution_as_the_host_does(sort):
    """The host's IK collision retry (tests/test_motion.py's case) in `solve_waypoint`: with
    pink_polygon put on Alice's elbow as her first IK solution of a low point has it, the jitted
    choice is another restart's solution, free and on target; with the polygon where it lies the
    first choice stays."""
    env = sort.env
    planner, bp = env.arms.planner, env.arm_planner
    host, sp = planner.host, planner.space
    none = collision.Holding.none(len(env.agents))
    q0 = planner.home()
    s = sp.arm_slices[0]
    _, quat = planner.tool_pose(q0, "Alice")
    target = np.array([-0.47, 0.01, 0.08])
    obj = np.asarray(env.reset(jax.random.key(0)).qpos, float)
    solve = ik.jit(bp.solve_waypoint)
    n = len(env.agents)
    pos, quats = np.zeros((n, 3)) + target, np.tile(quat, (n, 1))
    valid = np.arange(n) == 0
    ctx = lambda o: (jnp.full(n, -1, jnp.int32), jnp.tile(IDENTITY, (n, 1)),
                     jnp.asarray(o, jnp.float32), jnp.zeros((sp.L, sp.L), bool))
    args = (jnp.asarray(q0, jnp.float32), jnp.asarray(pos, jnp.float32), jnp.asarray(quats, jnp.float32),
            jnp.asarray(valid), jax.random.key(0), jnp.asarray(q0, jnp.float32))
    first, ok, _, _ = jax.device_get(solve(*args, ctx(obj)))
    assert ok[0] and not host.check(first, obj, none).any()
    blocked = obj.copy()
    blocked[7:10] = host.place(first, obj, none).xpos[sp.model.body("Alice/link3").id]
    assert sp.pair_names(host.check(first, blocked, none)) == ["Alice-pink_polygon"]
    q, ok, _, _ = jax.device_get(solve(*args, ctx(blocked)))
    assert ok[0] and not host.check(q, blocked, none).any()
    assert np.linalg.norm(q[s] - first[s]) > 0.1
    assert np.linalg.norm(planner.tool_pose(q, "Alice")[0] - target) < 0.011
    np.testing.assert_allclose(q[sp.arm_slices[1].start:], q0[sp.arm_slices[1].start:], atol=1e-6)   # the others stay


@pytest.mark.slow       # 6 s on the 2-core CPU: the full suite only
def test_cond_any_runs_its_branch_for_every_lane_or_none():
    """Under vmap (and a vmapped scan) `cond_any` gives `lax.cond`'s results lane by lane, and runs
    the true branch not at all when no lane's predicate holds."""
    calls = []

    def true_fn(x, y):
        jax.debug.callback(lambda: calls.append(1))
        return 2 * x + y, x.sum()

    false_fn = lambda x, y: (x - 1, jnp.zeros(()))
    scan = lambda branch: jax.jit(jax.vmap(lambda c: jax.lax.scan(
        lambda c, i: branch(c[0] > 0, true_fn, false_fn, c, i), c, jnp.arange(3.0))))
    mixed = jnp.array([[1.0, 2.0], [-5.0, 0.0]])
    for a, b in zip(jax.tree.leaves(scan(cond_any)(mixed)), jax.tree.leaves(scan(jax.lax.cond)(mixed))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    calls.clear()
    out = jax.device_get(scan(cond_any)(jnp.array([[-1.0, 2.0], [-5.0, 0.0]])))
    assert not calls
    np.testing.assert_array_equal(out[0], [[-4.0, -1.0], [-8.0, -3.0]])
    unbatched = jax.jit(lambda x: cond_any(x[0] > 0, true_fn, false_fn, x, 1.0))
    np.testing.assert_array_equal(np.asarray(unbatched(mixed[0])[0]), [3.0, 5.0])


def test_cond_some_runs_its_branch_for_the_true_lanes_only():
    """`cond_some` gives `lax.cond`'s results lane by lane under a vmapped scan, and its true branch
    runs on the lanes whose predicate holds, in sub-batches of `share` of the batch (the last one
    padded), not on the whole batch."""
    lanes = []

    def true_fn(x, y):
        jax.debug.callback(lambda v: lanes.append(1), x)      # batched: once per lane the branch runs on
        return 2 * x + y, x.sum()

    false_fn = lambda x, y: (x - 1, jnp.zeros(()))
    x = np.random.default_rng(0).normal(size=(16, 2)).astype(np.float32)
    run = lambda branch: jax.device_get(jax.jit(jax.vmap(lambda c: jax.lax.scan(
        lambda c, i: branch(c[0] > 0, true_fn, false_fn, c, i), c, jnp.arange(3.0))))(x))
    want = run(jax.lax.cond)
    c, true_per_step = x.copy(), []
    for t in range(3):                                          # the lanes that take the branch, step by step
        on = c[:, 0] > 0
        true_per_step.append(int(on.sum()))
        c = np.where(on[:, None], 2 * c + t, c - 1)
    assert 0 < sum(true_per_step) < 3 * 16
    for share in (0.125, 0.5, 1.0):
        lanes.clear()
        got = run(lambda *a: cond_some(*a, share=share))
        jax.effects_barrier()
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_array_equal(a, b)
        m = int(np.ceil(share * 16))
        assert len(lanes) == sum(-(-n // m) * m for n in true_per_step), share
    lanes.clear()
    jax.block_until_ready(jax.jit(jax.vmap(lambda c: cond_some(c[0] > 1e9, true_fn, false_fn, c, 1.0)))(x))
    jax.effects_barrier()
    assert not lanes                                            # no lane: the branch never runs
    np.testing.assert_array_equal(np.asarray(cond_some(jnp.array(True), true_fn, false_fn, x[0], 1.0)[0]), 2 * x[0] + 1)
