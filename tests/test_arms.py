"""Robot arms for DV-RoCoBench: the UR5e / Panda models match their DH
kinematics, every level's scene with arms compiles in C MuJoCo and MJX and leaves the task's own
scene unchanged, batched MJX IK solves >= 99% of reachable targets and the expert's pick/place
targets, fails (as does the reach check) outside the reach, and the C MuJoCo host solver gives the
same answers. Two MJX solvers are compiled (one per arm kind), once, at one batch size."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from readjax.envs.rocobench import LEVELS, scene as base_scene
from readjax.envs.rocobench.arms import ik as IK
from readjax.envs.rocobench.arms import models, scene as arm_scene
from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()
from mujoco import mjx  # noqa: E402

ALL = tuple(f"{f}/{lv}" for f, lvs in LEVELS.items() for lv in lvs)
N_REACHABLE, N_FAR = 120, 8           # one MJX batch of 128 targets per arm


@pytest.fixture(scope="module")
def sort_scene():
    return arm_scene.arm_scene(readjax.envs.make("sort/sort1"))


@pytest.mark.slow       # 8 s on the 2-core CPU: the full suite only
def test_every_level_compiles_with_arms_in_mujoco_and_mjx():
    for name in ALL:
        env = readjax.envs.make(name)
        default_xml = base_scene.build_xml(env.spec)
        sc = arm_scene.arm_scene(env)
        # The task's own scene is untouched; its objects keep the first qpos entries.
        assert base_scene.build_xml(env.spec) == default_xml
        assert env.mj_model.nq == 7 * len(env.spec.objects)
        n_obj = env.mj_model.nq
        np.testing.assert_allclose(sc.model.qpos0[:n_obj], env.mj_model.qpos0)
        assert [a.agent for a in sc.arms] == list(env.agents)
        assert sc.model.nu == sum(a.n_joints for a in sc.arms)
        assert min(a.qpos_adr[0] for a in sc.arms) == n_obj
        d = mujoco.MjData(sc.model)
        d.qpos[:] = sc.home_qpos
        mujoco.mj_forward(sc.model, d)
        names = [(sc.model.geom(c.geom1).name, sc.model.geom(c.geom2).name) for c in d.contact[:d.ncon]]
        assert not [n for n in names if "/" in n[0] + n[1]], "arms touch something at home"
        for a in sc.arms:
            z_axis = d.site_xmat[sc.model.site(a.site).id].reshape(3, 3)[:, 2]
            assert z_axis[2] < -0.99                           # home: the tool points down
            tcp = d.site_xpos[sc.model.site(a.site).id]
            assert abs(tcp[1]) < abs(a.pos[1])                 # ... in front of the base, over the table
        m = mjx.put_model(sc.model)
        mjx.make_data(m)                                       # fails on a geom pair MJX cannot collide
        from mujoco.mjx._src import collision_driver
        for g1, g2, _ in collision_driver.geom_pairs(sc.model):
            t = tuple(sorted((int(sc.model.geom_type[g1]), int(sc.model.geom_type[g2]))))
            assert t != tuple(sorted((int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_BOX))))


def test_position_actuators_hold_home_and_track(sort_scene):
    m = sort_scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = sort_scene.home_qpos
    d.ctrl[:] = sort_scene.home_ctrl
    for _ in range(200):
        mujoco.mj_step(m, d)
    arm_q = np.concatenate([d.qpos[list(a.qpos_adr)] - a.home for a in sort_scene.arms])
    assert np.isfinite(d.qpos).all() and np.abs(arm_q).max() < 0.01


@pytest.mark.parametrize("kind", [models.UR5E, models.PANDA], ids=lambda k: k.name)
def test_forward_kinematics_match_dh(kind):
    model = mujoco.MjModel.from_xml_string(models.standalone_xml(kind, pos=(0.3, -0.2, 0.1), yaw=0.7))
    d = mujoco.MjData(model)
    site = model.site("arm/flange_site").id
    rng = np.random.default_rng(0)
    base = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    base[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    worst = 0.0
    for _ in range(200):
        slide = rng.uniform(-1.3, 1.3)
        q = np.array([rng.uniform(lo, hi) for lo, hi in kind.limits])
        d.qpos[:] = np.concatenate([[slide], q])
        mujoco.mj_kinematics(model, d)
        b = base.copy()
        b[:3, 3] = (0.3 + slide, -0.2, 0.1)
        T = b @ models.dh_fk(kind, q)
        cy, sy = np.cos(kind.flange_yaw), np.sin(kind.flange_yaw)
        R = T[:3, :3] @ np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        worst = max(worst, np.abs(d.site_xpos[site] - T[:3, 3]).max(), np.abs(d.site_xmat[site].reshape(3, 3) - R).max())
    assert worst < 1e-9
    if kind is models.UR5E:   # the published zero pose: flange at (a2 + a3, -(d4 + d6), d1 - d5)
        np.testing.assert_allclose(models.dh_fk(kind, np.zeros(6))[:3, 3], (-0.8172, -0.2329, 0.0628), atol=1e-9)


def test_the_hosts_quaternion_of_a_matrix_is_the_branch_free_ones_bit_for_bit():
    """The host IK's `mat_to_quat` of one float64 matrix (only the chosen candidate computed) gives
    the branch-free formula's numbers exactly: random rotations, the four branches' extremes, ties
    and matrices that are no rotation."""
    rng = np.random.default_rng(0)
    mats = [np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(3000)] + [rng.normal(size=(3, 3)) for _ in range(300)]
    mats += [np.eye(3), -np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]), np.zeros((3, 3))]
    branches = set()
    for R in mats:
        got, want = IK.mat_to_quat(R, np), IK.mat_to_quat_branch_free(R, np)
        np.testing.assert_array_equal(got, want)
        branches.add(int(np.argmax([np.trace(R), R[0, 0], R[1, 1], R[2, 2]])))
    assert branches == {0, 1, 2, 3}


def _targets(host, rng, n):
    """Targets from FK of random in-limit configurations (tool above the table top)."""
    pos, quat = [], []
    while len(pos) < n:
        q = rng.uniform(host.lo, host.hi)
        p, R, _ = host.fk(q)
        if p[2] > 0.02:
            pos.append(p)
            quat.append(IK.mat_to_quat(R, np))
    return np.array(pos), np.array(quat)


@pytest.fixture(scope="module", params=["Alice", "Bob"])      # sort: Alice a UR5e, Bob a Panda
def solved(request, sort_scene):
    arm = sort_scene.arm(request.param)
    solver, host = IK.make_ik(arm), IK.make_ik(arm, host=True)
    pos, quat = _targets(host, np.random.default_rng(1), N_REACHABLE)
    far = np.array([[arm.pos[0], arm.pos[1] - np.sign(arm.pos[1]) * 2.0, 0.3],     # 2 m across the table
                    [arm.pos[0] + 3.0, arm.pos[1], 0.3],                          # beyond the slide
                    [arm.pos[0], 0.0, -0.3],                                      # under the table
                    [arm.pos[0], arm.pos[1], 1.6]] * 2)                           # far overhead
    pos = np.concatenate([pos, far])
    quat = np.concatenate([quat, np.tile(IK.down_quat(0.0), (N_FAR, 1))])
    q0 = np.tile(np.asarray(arm.home), (len(pos), 1))
    keys = jax.random.split(jax.random.key(0), len(pos))
    res = jax.device_get(solver.solve_batch(keys, q0, pos, quat))
    starts = np.asarray(jax.vmap(solver.starts)(keys, jnp.asarray(q0), jnp.asarray(pos)))
    return arm, solver, host, pos, quat, starts, res


@pytest.mark.slow       # 24 s on the 2-core CPU: the full suite only
def test_ik_solves_reachable_targets_and_fails_outside_reach(solved):
    arm, solver, host, pos, quat, starts, res = solved
    ok = res.success[:N_REACHABLE]
    assert ok.mean() >= 0.99, (arm.agent, ok.mean())
    assert (res.pos_err[:N_REACHABLE][ok] < 0.01).all() and (res.rot_err[:N_REACHABLE][ok] < 0.1).all()
    assert (res.q >= host.lo - 1e-6).all() and (res.q <= host.hi + 1e-6).all()
    reach = IK.reach_of(arm)
    assert bool(np.all(reach.ok(pos[:N_REACHABLE], np)))
    assert not np.any(reach.ok(pos[N_REACHABLE:], np)), "out of reach"
    # IK knows no table: the point under the table top is only refused by the reach check.
    beyond = np.array([p[2] > 0 for p in pos[N_REACHABLE:]])
    assert not res.success[N_REACHABLE:][beyond].any(), "IK failed"
    # The solution really puts the site there (C MuJoCo's forward kinematics).
    for k in np.nonzero(ok)[0][:5]:
        p, R, _ = host.fk(res.q[k])
        assert np.linalg.norm(p - pos[k]) < 0.01


@pytest.mark.slow       # 16-22 s alone on the 2-core CPU (the MJX IK solver's compile): the full suite only
def test_host_ik_gives_the_same_solutions(solved):
    arm, solver, host, pos, quat, starts, res = solved
    for k in list(range(4)) + [N_REACHABLE]:                  # four reachable targets, one far
        h = host.solve_from(starts[k], pos[k], quat[k], q0=arm.home)
        assert h.success == bool(res.success[k])
        if h.success:
            np.testing.assert_allclose(h.q, res.q[k], atol=2e-3)


def _expert_targets(name, seed=0):
    """The expert's pick / place end-effector points of one episode, and each 0.1 m above."""
    env = readjax.envs.make(name)
    plan = jax.jit(lambda s: (env.expert(s), env.motion(env.symbolic(s), s, env.expert(s))))
    s = env.reset(jax.random.key(seed))
    out = []
    for _ in range(env.params.horizon):
        a, mot = plan(s)
        a = np.asarray(a)
        for i in np.nonzero(a)[0]:
            for p in (np.asarray(mot.pick[i], float), np.asarray(mot.place[i], float)):
                out += [(i, p), (i, p + np.array([0.0, 0.0, 0.1]))]
        s, _, _, info = env.step_host(s, a)
        if bool(info["success"]):
            break
    return env, out


@pytest.mark.parametrize("name", ["sort/sort4", "sort/sort5", "sweep/Y1_G2", "sandwich/recipe2"])
@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_ik_reaches_the_experts_targets(name):
    """Gripper pointing down at every point the expert moves an end-effector to (host IK, the same
    solver). Make Sandwich's UR5e (Chad) reaches its far row of foods (y = 0.2) because it stands
    0.1 m closer than RoCo's placement (`scene.SHIFTS`; at RoCo's it could not: docs/arms.md)."""
    env, targets = _expert_targets(name)
    sc = arm_scene.arm_scene(env)
    rng = np.random.default_rng(0)
    for i, arm in enumerate(sc.arms):
        pts = [p for j, p in targets if j == i]
        host, reach = IK.make_ik(arm, host=True), IK.reach_of(arm)
        assert all(bool(reach.ok(p, np)) for p in pts)
        ok = np.array([host.solve(rng, arm.home, p, IK.down_quat(0.0)).success for p in pts])
        assert ok.mean() >= 0.99, (name, arm.agent, ok.mean())
