"""DV-RoCoBench in MuJoCo: every level resets, verifies and steps; the expert solves every level in
its fewest steps; each rule violation is detected and not simulated; MJX (jit + vmap) and C MuJoCo
give the same symbolic outcome; reset_random states are legal, varied and solvable; parse errors
say what is wrong. Episodes step in C MuJoCo (`step_host`); MJX is compiled once per family."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from readjax.envs.errors import ParseError
from readjax.envs.rocobench import LEVELS, base, physics

FEWEST_STEPS = {
    "sweep/Y1_G1": 5, "sweep/Y1_G2": 7, "sweep/Y2_G2": 9, "sweep/Y2_G3": 11, "sweep/Y3_G3": 13,
    "sandwich/recipe1": 4, "sandwich/recipe2": 6, "sandwich/recipe3": 8, "sandwich/recipe4": 10,
    "sort/sort1": 1, "sort/sort2": 2, "sort/sort3": 2, "sort/sort4": 3, "sort/sort5": 4,
}
ALL = tuple(f"{f}/{lv}" for f, lvs in LEVELS.items() for lv in lvs)


@functools.lru_cache(maxsize=None)
def env_of(name):
    env = readjax.envs.make(name)
    env._jit = {"expert": jax.jit(env.expert), "verify": jax.jit(env.verify), "sym": jax.jit(env.symbolic),
                "features": jax.jit(env.features), "reset_random": jax.jit(env.reset_random)}
    return env


def run_expert(env, state, limit=15):
    for t in range(limit):
        state, reward, done, info = env.step_host(state, env._jit["expert"](state))
        assert not np.asarray(info["violations"]).any(), "the expert broke a rule"
        if bool(info["success"]):
            return t + 1, state
    return None, state


def test_registry_lists_all_14_levels():
    assert set(ALL) <= set(readjax.envs.names()) and len(ALL) == 14
    with pytest.raises(KeyError, match="valid names"):
        readjax.envs.make("sweep/Y9_G9")
    with pytest.raises(TypeError, match="unknown parameter"):
        readjax.envs.make("sort/sort1", horizn=3)


@pytest.mark.parametrize("name", ALL)
def test_expert_solves_every_level_in_its_fewest_steps(name):
    env = env_of(name)
    for seed in range(3):
        s0 = env.reset(jax.random.key(seed))
        assert env.params.horizon == 15 and int(s0.time) == 0
        assert not env.solved(env._jit["sym"](s0))
        steps, final = run_expert(env, s0)
        assert steps == FEWEST_STEPS[name], (name, seed, steps)
        assert int(final.time) == steps
        assert env._jit["features"](final).shape == env._jit["features"](s0).shape


@pytest.mark.parametrize("family", tuple(LEVELS))
def test_seeds_randomise_placements(family):
    env = env_of(f"{family}/{LEVELS[family][-1]}")
    qpos = [np.asarray(env.reset(jax.random.key(k)).qpos) for k in range(4)]
    assert all(not np.allclose(qpos[0], q) for q in qpos[1:])


@pytest.mark.parametrize("family", tuple(LEVELS))
def test_all_wait_changes_nothing_and_earns_zero(family):
    env = env_of(f"{family}/{LEVELS[family][0]}")
    s = env.reset(jax.random.key(0))
    timings = {}
    s2, r, done, info = env.step_host(s, np.zeros(env.n_agents, np.int32), timings=timings)
    assert float(r) == 0.0 and not bool(info["success"])
    np.testing.assert_array_equal(np.asarray(s2.qpos), np.asarray(s.qpos))
    np.testing.assert_array_equal(np.asarray(s2.mocap), np.asarray(s.mocap))
    assert int(s2.time) == 1
    assert "physics_s" not in timings             # not simulated at all
    env.step_host(s, env._jit["expert"](s), timings=timings)
    assert timings["physics_s"] > 0


@pytest.mark.parametrize("family", tuple(LEVELS))
def test_reset_random_states_are_legal_varied_and_solvable(family):
    env = env_of(f"{family}/{LEVELS[family][-1]}")
    states = [env._jit["reset_random"](jax.random.key(k)) for k in range(12)]
    feats = np.stack([np.asarray(env._jit["features"](s)) for s in states])
    assert len({f.tobytes() for f in feats}) == 12
    syms = [jax.device_get(env._jit["sym"](s)) for s in states]
    if family == "sweep":
        assert any(s.in_pan.any() for s in syms) and any(s.in_bin.any() for s in syms)
        assert all(not (s.in_pan | s.in_bin)[~np.asarray(env.target)].any() for s in syms)
    elif family == "sandwich":
        assert any(s.prefix > 0 for s in syms) and any((s.held_by >= 0).any() for s in syms)
        assert all(s.prefix == s.on_board.sum() for s in syms)          # stacks are correct prefixes
    else:
        assert all((s.panel >= 0).all() and len(set(s.panel.tolist())) == 3 for s in syms)
        assert len({tuple(s.panel.tolist()) for s in syms}) > 3
    for s in states[:3]:
        steps, _ = run_expert(env, s)
        assert steps is not None


# ------------------------------------------------------------------ violations
def codes(env, state, text):
    a = env.parse(text)
    return np.asarray(env._jit["verify"](state, a)).tolist(), a


def assert_not_simulated(env, state, a):
    s2, r, _, info = env.step_host(state, a)
    assert np.asarray(info["violations"]).any() and float(r) == 0.0
    np.testing.assert_array_equal(np.asarray(s2.qpos), np.asarray(state.qpos))
    np.testing.assert_array_equal(np.asarray(s2.eq), np.asarray(state.eq))


def test_sweep_violations():
    env = env_of("sweep/Y1_G1")
    s = env.reset(jax.random.key(0))
    v, a = codes(env, s, "NAME Alice ACTION SWEEP yellow_cube_1\nNAME Bob ACTION DUMP")
    assert v == [base.CANNOT_DO, base.CANNOT_DO]
    assert_not_simulated(env, s, a)
    assert codes(env, s, "NAME Alice ACTION DUMP\nNAME Bob ACTION WAIT")[0] == [base.NOTHING_TO_DUMP, base.OK]
    assert codes(env, s, "NAME Alice ACTION WAIT\nNAME Bob ACTION SWEEP yellow_cube_1")[0] == [base.OK, base.TOOLS_NOT_AT_CUBE]
    # Only the broom beside the cube is not enough either.
    s1, *_ = env.step_host(s, env.parse("NAME Alice ACTION MOVE green_cube_1\nNAME Bob ACTION MOVE yellow_cube_1"))
    assert codes(env, s1, "NAME Alice ACTION WAIT\nNAME Bob ACTION SWEEP yellow_cube_1")[0] == [base.OK, base.TOOLS_NOT_AT_CUBE]
    s2, *_ = env.step_host(s, env.parse("NAME Alice ACTION MOVE yellow_cube_1\nNAME Bob ACTION MOVE yellow_cube_1"))
    assert codes(env, s2, "NAME Alice ACTION MOVE green_cube_1\nNAME Bob ACTION SWEEP yellow_cube_1")[0] == [base.MUST_WAIT, base.OK]
    s3, r, *_ = env.step_host(s2, env.parse("NAME Alice ACTION WAIT\nNAME Bob ACTION SWEEP yellow_cube_1"))
    assert float(r) == 1.0                               # the paper's reward: a target cube swept in
    assert codes(env, s3, "NAME Alice ACTION MOVE yellow_cube_1\nNAME Bob ACTION WAIT")[0] == [base.ALREADY_DONE, base.OK]
    assert "both the dustpan and the broom" in " ".join(env.violation_text([base.OK, base.TOOLS_NOT_AT_CUBE], [0, 2]))


def test_sweep_distractor_is_penalised_and_blocks_success():
    env = env_of("sweep/Y1_G1")
    s = env.reset(jax.random.key(1))
    s, *_ = env.step_host(s, env.parse("NAME Alice ACTION MOVE pink_cube_1\nNAME Bob ACTION MOVE pink_cube_1"))
    s, r, *_ = env.step_host(s, env.parse("NAME Alice ACTION WAIT\nNAME Bob ACTION SWEEP pink_cube_1"))
    assert float(r) == -1.0
    steps, final = run_expert(env, s)             # the expert dumps the targets, and the pink cube with them
    sym = jax.device_get(env._jit["sym"](final))
    assert steps is None and sym.in_bin[np.asarray(env.target)].all() and sym.in_bin[env.object_names.index("pink_cube_1")]


def test_sandwich_violations():
    env = env_of("sandwich/recipe1")
    s = env.reset(jax.random.key(0))
    sym = jax.device_get(env._jit["sym"](s))
    right = [f for f, x in zip(env.object_names, sym.xyz[:, 0]) if x > 0]
    left = [f for f, x in zip(env.object_names, sym.xyz[:, 0]) if x < 0]
    v, a = codes(env, s, f"NAME Chad ACTION PICK {left[0]}\nNAME Dave ACTION PUT {left[0]} on cutting_board")
    assert v == [base.UNREACHABLE, base.NOT_HOLDING]
    assert_not_simulated(env, s, a)
    assert codes(env, s, f"NAME Chad ACTION PICK {right[0]}\nNAME Dave ACTION PICK {right[0]}")[0] == [base.COLLISION, base.COLLISION]
    s1, *_ = env.step_host(s, env.parse(f"NAME Chad ACTION PICK {right[0]}\nNAME Dave ACTION PICK {left[0]}"))
    assert codes(env, s1, f"NAME Chad ACTION PICK {right[1]}\nNAME Dave ACTION WAIT")[0] == [base.HANDS_FULL, base.OK]
    two = f"NAME Chad ACTION PUT {right[0]} on cutting_board\nNAME Dave ACTION PUT {left[0]} on table"
    assert codes(env, s1, two)[0] == [base.TWO_PUTS, base.TWO_PUTS]
    s2, *_ = env.step_host(s1, env.parse(f"NAME Chad ACTION PUT {right[0]} on cutting_board\nNAME Dave ACTION WAIT"))
    sym2 = jax.device_get(env._jit["sym"](s2))
    assert sym2.on_board[env.object_names.index(right[0])] and (sym2.held_by == -1).sum() == len(env.object_names) - 1
    v, a = codes(env, s2, f"NAME Chad ACTION WAIT\nNAME Dave ACTION PUT {left[0]} on cutting_board")
    assert v == [base.OK, base.OCCUPIED]               # the board has food: put it on the top food
    s3, *_ = env.step_host(s2, env.parse(f"NAME Chad ACTION WAIT\nNAME Dave ACTION PUT {left[0]} on {right[0]}"))
    assert codes(env, s3, f"NAME Chad ACTION PICK {right[0]}\nNAME Dave ACTION WAIT")[0] == [base.OCCUPIED, base.OK]
    stack = sorted((l, f) for f, l in zip(env.object_names, jax.device_get(env._jit["sym"](s3)).level) if l >= 0)
    assert [f for _, f in stack] == [right[0], left[0]]


def test_sort_violations():
    env = env_of("sort/sort4")
    s = env.reset(jax.random.key(0))
    sym = jax.device_get(env._jit["sym"](s))
    panel = {c: int(p) + 1 for c, p in zip(env.object_names, sym.panel)}
    far = next(c for c, p in panel.items() if p > 3)     # a cube outside Alice's reach
    v, a = codes(env, s, f"NAME Alice ACTION PICK {far} PLACE panel1\nNAME Bob ACTION WAIT\nNAME Chad ACTION WAIT")
    assert v == [base.UNREACHABLE, base.OK, base.OK]
    assert_not_simulated(env, s, a)
    near = [c for c, p in panel.items() if 5 <= p <= 7]
    if near:
        c = near[0]
        t = "panel4" if c != "pink_polygon" else "panel2"
        assert codes(env, s, f"NAME Alice ACTION WAIT\nNAME Bob ACTION WAIT\nNAME Chad ACTION PICK {c} PLACE panel4")[0][2] \
            in (base.UNREACHABLE, base.TARGET_PANEL)
    # Bob may not put a cube on panel4 unless it is the pink one, nor on an occupied panel.
    cfg = jnp.array([2, 4, 6])                             # blue on panel3, pink on panel5, yellow on panel7
    s = s.replace(qpos=env.reset(jax.random.key(0)).qpos)
    xyz, mocap, eq = env._place(jax.random.key(1), cfg), env._home, jnp.zeros(9, bool)
    s = env._state(xyz, mocap, eq)
    assert codes(env, s, "NAME Alice ACTION WAIT\nNAME Bob ACTION PICK blue_square PLACE panel4\nNAME Chad ACTION WAIT")[0] \
        == [base.OK, base.TARGET_PANEL, base.OK]
    assert codes(env, s, "NAME Alice ACTION WAIT\nNAME Bob ACTION PICK blue_square PLACE panel5\nNAME Chad ACTION WAIT")[0] \
        == [base.OK, base.OCCUPIED, base.OK]
    v = codes(env, s, "NAME Alice ACTION PICK blue_square PLACE panel2\nNAME Bob ACTION PICK blue_square PLACE panel4\n"
                      "NAME Chad ACTION WAIT")[0]
    assert v[0] == base.COLLISION and v[1] == base.COLLISION
    s2, r, *_ = env.step_host(s, env.parse("NAME Alice ACTION PICK blue_square PLACE panel2\n"
                                           "NAME Bob ACTION PICK pink_polygon PLACE panel4\nNAME Chad ACTION PICK yellow_trapezoid PLACE panel6"))
    assert float(r) == 3.0
    sym2 = jax.device_get(env._jit["sym"](s2))
    assert sym2.panel.tolist() == [1, 3, 5] and env.solved(sym2)


# ------------------------------------------------------------------ text
def test_parse_errors_say_what_is_wrong():
    sweep, sandwich, sort = env_of("sweep/Y1_G1"), env_of("sandwich/recipe1"), env_of("sort/sort1")
    cases = [
        (sweep, "NAME Alice ACTION MOVE trash_bin\nNAME Bob ACTION WAIT", "must be a cube"),
        (sweep, "NAME Alice ACTION JUMP\nNAME Bob ACTION WAIT", "unknown action 'jump'"),
        (sweep, "NAME Alice ACTION MOVE purple_cube_1\nNAME Bob ACTION WAIT", "unknown object 'purple_cube_1'"),
        (sweep, "NAME Alice ACTION WAIT", "no action for Bob"),
        (sweep, "NAME Carol ACTION WAIT\nNAME Bob ACTION WAIT", "unknown robot"),
        (sandwich, "NAME Chad ACTION PUT ham on ham\nNAME Dave ACTION WAIT", "cannot be put on itself"),
        (sandwich, "NAME Chad ACTION PICK pizza\nNAME Dave ACTION WAIT", "unknown object 'pizza'"),
        (sort, "NAME Alice ACTION PICK blue_square\nNAME Bob ACTION WAIT\nNAME Chad ACTION WAIT", "PICK <cube> PLACE <panel>"),
        (sort, "EXECUTE\nno plan here", "no line of the form"),
    ]
    for env, text, message in cases:
        with pytest.raises(ParseError, match=message):
            env.parse(text)
    # RoCo's format with EXECUTE, brackets, case and punctuation are fine; one robot's line alone too.
    a = sort.parse("EXECUTE\nNAME alice ACTION pick [blue_square] place [panel2].\nNAME Bob ACTION WAIT\nNAME Chad ACTION WAIT")
    assert [sort.action_names()[i] for i in a] == ["PICK blue_square PLACE panel2", "WAIT", "WAIT"]
    assert sandwich.action_names()[sandwich.parse("NAME Dave ACTION PUT ham on cutting_board", "Dave")] == \
        "PUT ham on cutting_board"


def test_describe_gives_each_robot_its_partial_view():
    env = env_of("sort/sort4")
    s = env.reset(jax.random.key(0))
    full, bob = env.describe(s), env.describe(s, "Bob")
    assert "Alice must put blue_square on panel2" in full and "Time step: 0 of 15" in full
    assert bob.splitlines()[1].startswith("You are Bob") and "you cannot reach it" in bob
    sweep = env_of("sweep/Y2_G3")
    text = sweep.describe(sweep.reset(jax.random.key(0)), "Alice")
    assert "yellow_cube_2" in text.splitlines()[0] and "You are Alice" in text


# ------------------------------------------------------------------ MJX against C MuJoCo
@pytest.mark.parametrize("family", tuple(LEVELS))
def test_mjx_merges_each_objects_welds_and_the_rules_never_switch_on_two(family):
    """MJX has one weld per object (physics.MjxPhysics), held where its active robot weld holds it;
    along the expert's episode, from reset and from reset_random, no substep's schedule has two
    welds of one object on."""
    env = env_of(f"{family}/{LEVELS[family][-1]}")
    merge = physics.weld_merge(env.mj_model)
    assert merge is not None and env.physics.model.neq == len(env.object_names) < env.mj_model.neq
    schedule = jax.jit(lambda s, a: physics.schedule(env.motion(env.symbolic(s), s, a), s.mocap, s.eq))
    for s in (env.reset(jax.random.key(0)), env._jit["reset_random"](jax.random.key(1))):
        for _ in range(FEWEST_STEPS[f"{family}/{LEVELS[family][-1]}"]):
            a = env._jit["expert"](s)
            mocap, eq = schedule(s, a)
            assert (np.asarray(eq, np.float32) @ merge["onehot"]).max(initial=0) <= 1
            active, target = physics.merged_welds(merge, mocap[-1], eq[-1])
            w = np.flatnonzero(np.asarray(eq[-1]))
            obj = merge["onehot"][w].argmax(-1)
            np.testing.assert_array_equal(np.asarray(active), np.isin(np.arange(len(env.object_names)), obj))
            np.testing.assert_allclose(np.asarray(target)[obj], np.asarray(mocap[-1])[merge["robot"][w]] + merge["offset"][w], atol=1e-6)
            s, _, done, _ = env.step_host(s, a)
            if bool(done):
                break


@pytest.mark.slow       # MJX's batched programs compile
@pytest.mark.parametrize("name", ("sort/sort4", "sweep/Y1_G1", "sandwich/recipe1"))
def test_mjx_batched_and_c_mujoco_agree(name):
    """The expert from reset and random actions from reset_random, 4 steps, 4 envs under jit(vmap):
    the symbolic state after every step equals C MuJoCo's for each env stepped alone."""
    env = env_of(name)
    n_env, steps = 4, 4
    keys = jax.random.split(jax.random.key(7), n_env)
    starts = [env.reset(keys[0]), env.reset(keys[1]), env._jit["reset_random"](keys[2]), env._jit["reset_random"](keys[3])]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *starts)
    step = jax.jit(jax.vmap(env.step))
    rng = np.random.default_rng(0)
    host = list(starts)
    n_actions = len(env.action_names())
    legal_random = 0
    for t in range(steps):
        actions = []
        for i in range(n_env):
            a = np.asarray(env._jit["expert"](host[i]))
            if i >= 2 and t % 2 == 0:
                a = rng.integers(0, n_actions, env.n_agents).astype(np.int32)
                legal_random += not np.asarray(env._jit["verify"](host[i], a)).any()
            actions.append(a)
        batch, r_b, _, info_b = step(batch, jnp.asarray(np.stack(actions)))
        for i in range(n_env):
            host[i], r_h, _, info_h = env.step_host(host[i], actions[i])
            sym_b = jax.device_get(env._jit["sym"](jax.tree.map(lambda x: x[i], batch)))
            sym_h = jax.device_get(env._jit["sym"](host[i]))
            for field in ("panel", "held", "in_pan", "in_bin", "on_table", "alice_at", "bob_at", "held_by",
                          "on_board", "covered", "level", "prefix"):
                if hasattr(sym_h, field):
                    np.testing.assert_array_equal(getattr(sym_b, field), getattr(sym_h, field), err_msg=f"{name} env {i} step {t} {field}")
            assert float(r_b[i]) == float(r_h)
            np.testing.assert_array_equal(np.asarray(info_b["violations"][i]), np.asarray(info_h["violations"]))
            np.testing.assert_allclose(np.asarray(batch.qpos[i]), np.asarray(host[i].qpos), atol=0.02)


def test_render_gives_an_image_or_skips_with_the_reason():
    from readjax.envs.rocobench.render import RenderUnavailable
    env = env_of("sort/sort1")
    try:
        img = env.render(env.reset(jax.random.key(0)), 160, 120)
    except RenderUnavailable as e:
        pytest.skip(str(e))
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8 and img.std() > 5


def test_sandwich_expert_takes_wrong_layers_off_first():
    env = env_of("sandwich/recipe2")
    s = env.reset(jax.random.key(0))
    for text in ("NAME Chad ACTION PICK bacon\nNAME Dave ACTION PICK ham",
                 "NAME Chad ACTION PUT bacon on cutting_board\nNAME Dave ACTION WAIT"):
        s, *_ = env.step_host(s, env.parse(text))
    assert int(jax.device_get(env._jit["sym"](s)).prefix) == 0          # bacon is not the bottom layer
    steps, _ = run_expert(env, s, limit=13)
    assert steps is not None


def food_pairs_touching(env, state) -> int:
    """Food pairs in contact in C MuJoCo (which collides every pair) at the state."""
    d = env.mj_data(state)
    table = env.mj_model.geom("table").id
    return len({(int(c.geom1), int(c.geom2)) for c in d.contact[:d.ncon] if table not in (c.geom1, c.geom2)})


def test_sandwich_food_pairs_touching_stay_under_the_mjx_cap():
    """MJX collides only the `touching_pairs` nearest food pairs (scene.py): in the expert's recipe4
    episodes, up to the full 9-layer stack, fewer pairs touch at every step."""
    env = env_of("sandwich/recipe4")
    cap = env.spec.touching_pairs
    assert 0 < cap < len(env.object_names) * (len(env.object_names) - 1) // 2
    for seed in range(2):
        s, most = env.reset(jax.random.key(seed)), 0
        for _ in range(FEWEST_STEPS["sandwich/recipe4"]):
            s, _, done, info = env.step_host(s, env._jit["expert"](s))
            most = max(most, food_pairs_touching(env, s))
        assert bool(info["success"]) and most == len(env.recipe) - 1 < cap


def test_collected_success_rate_is_the_tasks_success_not_any_progress():
    """A tabletop reward is per unit of progress: the dataset's success_rate counts solved episodes."""
    from readjax.critic import collect
    env = env_of("sort/sort5")
    data = collect.collect(env, jax.random.key(0), 16, collect.CollectConfig(eps=0.6, random_start=0.0, explore=0.0))
    total = np.bincount(data.episode, weights=data.reward, minlength=16)
    state, solved_total = env.reset(jax.random.key(0)), 0.0
    for _ in range(15):       # the expert's total reward from the same start: all of the progress
        state, r, done, info = env.step_host(state, env._jit["expert"](state))
        solved_total += float(r) * collect.reward_scale(env)
        if bool(info["success"]):
            break
    solved = np.isclose(total, solved_total)
    assert 0 < data.meta["success_rate"] < (total > 0).mean()
    assert data.meta["success_rate"] == pytest.approx(solved.mean())


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_refused_steps_are_also_recorded_as_wait_with_their_return():
    """`refused_as_wait`: every kept step the rules refused (the engine's as_wait, checked here against
    env.verify) gets an all-WAIT copy right after it, same features, reward and return; nothing else
    in the data changes."""
    from readjax.critic import collect
    env = env_of("sort/sort2")
    cfg = collect.CollectConfig(eps=0.6, random_start=0.0, explore=1.0)
    key = jax.random.key(3)
    out = collect.behavior_rollouts(env, cfg, states=True)(jax.random.split(key)[1], 8)   # collect's first chunk
    steps, kept = out.steps, np.asarray(out.kept)
    refused = (np.asarray(jax.vmap(jax.vmap(env.verify))(steps.state, steps.action)) != 0).any(-1)
    all_wait = (np.asarray(steps.action) == env.wait_action).all(-1)
    assert np.array_equal(np.asarray(steps.as_wait)[kept], (refused | all_wait)[kept])
    plain = collect.collect(env, key, 8, cfg, chunk=8, progress=False)
    twins = collect.collect(env, key, 8, dataclasses.replace(cfg, refused_as_wait=True), chunk=8, progress=False)
    doubled = (refused & ~all_wait)[kept]          # plain's rows in order, those to be copied
    assert 0 < doubled.sum() < len(plain) == kept.sum()
    idx = np.repeat(np.arange(len(plain)), 1 + doubled)
    for name in ("features", "reward", "done", "ret", "episode"):
        assert np.array_equal(getattr(twins, name), getattr(plain, name)[idx]), name
    expected = plain.actions[idx]
    expected[np.flatnonzero(idx[1:] == idx[:-1]) + 1] = env.wait_action
    assert np.array_equal(twins.actions, expected)
    assert twins.meta["refused_as_wait"] and not plain.meta["refused_as_wait"]


@pytest.mark.slow       # a collection and its MJX compile
def test_legal_exploring_actions_run_and_change_only_the_exploring_step():
    """`explore_legal`: the exploring action of every episode is a joint action the rules let run,
    not all WAIT, where a uniform random one is mostly refused; the start states, the step it is
    taken at and the behaviour's keys are those of the uniform draw."""
    from readjax.critic import collect
    env = env_of("sort/sort2")
    cfg = collect.CollectConfig(random_start=0.5, explore=1.0)
    key = jax.random.key(5)
    uniform = collect.behavior_starts(env, cfg)(key, 32)
    legal = collect.behavior_starts(env, dataclasses.replace(cfg, explore_legal=1.0))(key, 32)
    for a, b in zip(jax.tree.leaves((uniform.state, uniform.keys, uniform.forced_step)),
                    jax.tree.leaves((legal.state, legal.keys, legal.forced_step))):
        assert np.array_equal(np.asarray(jax.random.key_data(a) if jnp.issubdtype(a.dtype, jax.dtypes.prng_key) else a),
                              np.asarray(jax.random.key_data(b) if jnp.issubdtype(b.dtype, jax.dtypes.prng_key) else b))
    refused = lambda s: (np.asarray(jax.vmap(env.verify)(s.state, s.forced_action)) != 0).any(-1)
    assert not refused(legal).any() and (np.asarray(legal.forced_action) != env.wait_action).any(-1).all()
    assert refused(uniform).mean() > 0.5
    data = collect.collect(env, key, 8, dataclasses.replace(cfg, explore_legal=1.0), chunk=8, progress=False)
    assert data.meta["explore_legal"] == 1.0


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_a_fraction_of_legal_exploring_actions_mixes_the_two_draws_per_episode():
    """`explore_legal=0.5`: each episode's exploring action is exactly the legal draw or exactly the
    uniform draw of the same key (the two ends' actions), the legal one in about half the episodes;
    the start states, steps and keys stay the uniform draw's."""
    from readjax.critic import collect
    env = env_of("sort/sort2")
    cfg = collect.CollectConfig(random_start=0.5, explore=1.0)
    key, n = jax.random.key(6), 256
    draw = lambda f: collect.behavior_starts(env, dataclasses.replace(cfg, explore_legal=f))(key, n)
    uniform, legal, mixed = draw(0.0), draw(1.0), draw(0.5)
    assert np.array_equal(np.asarray(uniform.forced_step), np.asarray(mixed.forced_step))
    assert np.array_equal(np.asarray(jax.random.key_data(uniform.keys)), np.asarray(jax.random.key_data(mixed.keys)))
    u, g, m = (np.asarray(s.forced_action) for s in (uniform, legal, mixed))
    is_legal, is_uniform = (m == g).all(-1), (m == u).all(-1)
    assert (is_legal | is_uniform).all()
    picked = is_legal & ~is_uniform          # the draws that differ tell which kind an episode took
    differ = ~(u == g).all(-1)
    assert 0.35 < picked[differ].mean() < 0.65, picked[differ].mean()     # binomial, sd ~0.03 here


@pytest.mark.slow       # 33 s on the 2-core CPU: the full suite only
@pytest.mark.parametrize("task", ["sweep/Y2_G2", "sandwich/recipe2", "sort/sort3"])
def test_as_wait_from_the_rules_is_what_a_step_reports(task):
    """`as_wait` (no physics) agrees with the step's info["as_wait"] (C MuJoCo's step, the same
    rules) on refused, all-WAIT and running joint actions from start and unusual states."""
    from readjax.critic import collect
    env = readjax.envs.make(task)
    assert isinstance(env, readjax.envs.AsWaitTask)
    as_wait = jax.jit(env.as_wait)
    kinds = {True: 0, False: 0}
    for i in range(16):
        key = jax.random.key(i)
        state = (env.reset if i % 2 else env.reset_random)(key)
        action = (np.full(env.n_agents, env.wait_action) if i % 5 == 0 else
                  collect.random_joint_action(env, jax.random.fold_in(key, 1), ()) if i % 2 else
                  np.asarray(jax.jit(env.expert)(state)))
        reported = bool(env.step_host(state, action)[3]["as_wait"])
        assert bool(as_wait(state, action)) == reported, (i, action)
        kinds[reported] += 1
    assert kinds[True] and kinds[False]


@pytest.mark.slow       # 25 s alone on the 2-core CPU: the full suite only
def test_the_sign_check_gives_an_action_that_changes_only_the_time_the_returns_of_wait():
    """A pair whose action the rules refuse (or all WAIT) has WAIT's returns exactly: the check's
    stream that skips those rollouts gives every pair's returns bit for bit as running them all."""
    from readjax.critic import agreement, collect
    from readjax.progress import bar
    env = env_of("sort/sort2")
    cfg = collect.CollectConfig(refused_as_wait=True)
    n = 12
    made = agreement.programs(env, cfg)
    states = agreement.held_out_states(env, cfg, jax.random.key(0), n, made)
    legal, _ = made.legal(jax.random.split(jax.random.key(1), n), states)
    uniform = collect.random_joint_action(env, jax.random.key(2), (n,))
    mixed = jnp.where((jnp.arange(n) % 2 == 0)[:, None], legal, uniform)     # both kinds
    waits = jnp.full_like(mixed, env.wait_action)
    same = made.as_wait(states, mixed)
    refused = (np.asarray(jax.vmap(env.verify)(states, mixed)) != 0).any(-1)
    assert np.array_equal(same, refused) and same.any() and not same.all()
    keys = jax.random.split(jax.random.key(3), n)
    with bar("", 1, enabled=False) as b:
        fast = agreement.returns(made.q(4), keys, states, [waits, mixed], [same], 5, b)
        full = agreement.returns(made.q(4), keys, states, [waits, mixed], [np.zeros(n, bool)], 5, b)
    assert np.array_equal(fast[0], full[0]) and np.array_equal(fast[1], full[1])
    assert np.array_equal(full[1][same], full[0][same]) and not np.array_equal(full[1][~same], full[0][~same])
