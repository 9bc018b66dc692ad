"""Overcooked env contract: registry, expert, reset_random legality, verify, batching, render."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from overcooked_reference import reference_mdp, to_reference
from readjax.envs import rollout
from readjax.envs.gif import write_gif
from readjax.envs.overcooked import Overcooked, core, layouts


def test_registry_names_and_unknown_task():
    assert {"overcooked/cramped_room", "overcooked/forced_coordination"} <= set(readjax.envs.names())
    with pytest.raises(readjax.envs.UnknownTaskError) as err:
        readjax.envs.make("overcooked/cramped_rooom")
    assert "overcooked/cramped_room" in str(err.value) and "overcooked/forced_coordination" in str(err.value)


def test_paper_defaults_and_overrides():
    cramped, forced = readjax.envs.make("overcooked/cramped_room"), readjax.envs.make("overcooked/forced_coordination")
    assert (cramped.params.horizon, forced.params.horizon) == (20, 25)
    assert cramped.params.onions_per_soup == 2 and cramped.params.cook_time == 2 and cramped.params.stop_on_delivery
    env = readjax.envs.make("overcooked/cramped_room", horizon=50, stop_on_delivery=False, cook_time=20)
    assert (env.params.horizon, env.params.stop_on_delivery, env.params.cook_time) == (50, False, 20)
    with pytest.raises(TypeError, match="horizn"):
        readjax.envs.make("overcooked/cramped_room", horizn=5)
    with pytest.raises(ValueError):
        readjax.envs.make("overcooked/cramped_room", onions_per_soup=4)


def test_layouts_match_overcooked_ai():
    for name, lay in layouts.LAYOUTS.items():
        mdp = reference_mdp(readjax.envs.make(f"overcooked/{name}"))
        assert [lay.xy(c) for c in lay.start_cells] == list(mdp.start_player_positions)
        ref_terrain = ["".join(row) for row in mdp.terrain_mtx]
        ours = ["".join(layouts.TERRAIN_TO_CHAR[int(t)] for t in lay.terrain[y * lay.width:(y + 1) * lay.width])
                for y in range(lay.height)]
        assert ours == ref_terrain
    # Every player starts facing north, as in overcooked_ai's standard start state.
    assert np.all(np.asarray(readjax.envs.make("overcooked/cramped_room").reset().dir) == 0)


def test_layout_parser_rejects_bad_grids():
    for grid, msg in [("XXXX\nX1OX\nXPSX", "dish"), ("XPXXX\nX1OX\nXDSX", "ragged"), ("XP X\nX1OX\nXDSX", "border"),
                      ("XPDX\nX2OX\nXXSX", "numbered"), ("XPDQ\nX1OX\nXXSX", "invalid character")]:
        with pytest.raises(layouts.LayoutError, match=msg):
            layouts.Layout.from_grid(grid)
    lay = layouts.Layout.from_grid("XPDX\nX12X\nXOSX", name="tiny")
    env = Overcooked(lay, core.OvercookedParams(horizon=10))
    assert env.n_agents == 2 and env.reset().pos.tolist() == [5, 6]


def test_expert_delivers_within_horizon_from_standard_start(compiled):
    env = compiled.env
    stats = rollout.episodes(env, rollout.expert_policy(env), jax.random.key(0), 2)
    assert bool(stats.success.all())
    # Step counts reported in docs/tasks.md: 17 (cramped_room) and 23 (forced_coordination).
    assert int(stats.length[0]) <= env.params.horizon


def test_expert_keeps_working_from_random_states(compiled):
    env = readjax.envs.make(compiled.env.name, horizon=60)
    stats = jax.jit(lambda k: rollout.episodes(env, rollout.expert_policy(env), k, 256, start="random"))(
        jax.random.key(1))
    assert float(stats.success.mean()) >= 0.95, float(stats.success.mean())


def test_random_policy_rarely_succeeds(compiled):
    env = compiled.env
    stats = rollout.episodes(env, rollout.random_policy(env), jax.random.key(2), 256)
    assert float(stats.success.mean()) < 0.05


def test_reset_random_states_are_legal_and_varied(compiled):
    env = compiled.env
    lay = env.layout
    states = jax.vmap(env.reset_random)(jax.random.split(jax.random.key(3), 200))
    states = jax.tree.map(np.asarray, states)
    comp = lay.components
    mdp = reference_mdp(env)
    for k in range(200):
        s = jax.tree.map(lambda x: x[k], states)
        assert len(set(s.pos.tolist())) == env.n_agents
        assert all(comp[c] == comp[lay.start_cells[i]] for i, c in enumerate(s.pos))
        not_holdable = (lay.terrain != layouts.COUNTER) & (lay.terrain != layouts.POT)
        assert not s.objects[not_holdable].any()
        pots = lay.terrain == layouts.POT
        assert np.all(core.is_soup(s.objects[pots]) | (s.objects[pots] == 0))
        assert np.all((s.cook_tick[~pots] == -1)) and np.all(s.cook_tick <= env.params.cook_time)
        assert np.all((s.cook_tick[pots] == -1) | core.is_soup(s.objects[pots]))
        mdp._check_valid_state(to_reference(env, mdp, s))   # overcooked_ai's own legality check
    # Varied, and covering what the expert never starts from.
    assert len({(tuple(p), tuple(o)) for p, o in zip(states.pos, states.objects)}) > 150
    assert (states.held == core.DISH).any() and core.is_soup(states.held).any() and (states.held == core.ONION).any()
    pots = lay.terrain == layouts.POT
    assert (states.cook_tick[:, pots] >= env.params.cook_time).any() and (states.cook_tick[:, pots] == 1).any()
    assert (states.objects[:, lay.terrain == layouts.COUNTER] != 0).any()


def _state(env, cells_dirs, held=(0, 0), objects=None, ticks=None):
    s = env.reset()
    pos = [env.layout.cell(x, y) for (x, y), _ in cells_dirs]
    obj = np.zeros(env.layout.n_cells, np.int32) if objects is None else objects
    tk = np.full(env.layout.n_cells, -1, np.int32) if ticks is None else ticks
    return s.replace(pos=jnp.array(pos, jnp.int32), dir=jnp.array([d for _, d in cells_dirs], jnp.int32),
                     held=jnp.array(held, jnp.int32), objects=jnp.asarray(obj), cook_tick=jnp.asarray(tk))


def test_verify_reports_what_fails(cramped):
    env, verify = cramped.env, cramped.verify
    N, S, Ea, W, STAY, I = range(6)
    s = env.reset()   # Agent0 at (1,2) facing north (floor), Agent1 at (3,1) facing north (counter)
    # Agent0 turns to face the counter to its west (an effect); Agent1 already faces its counter.
    assert verify(s, jnp.array([W, N])).tolist() == [core.OK, core.BLOCKED]
    assert verify(s, jnp.array([I, I])).tolist() == [core.NOTHING_THERE, core.NOTHING_THERE]
    assert verify(s, jnp.array([N, STAY])).tolist() == [core.OK, core.OK]
    # Both step onto (2, 1): neither moves.
    s2 = _state(env, [((1, 1), 0), ((2, 2), 0)])
    assert verify(s2, jnp.array([Ea, N])).tolist() == [core.COLLISION, core.COLLISION]
    # Full hands at a dispenser; onion into a full pot; dish at a pot that is not ready; serving a non-soup.
    objects = np.zeros(20, np.int32)
    objects[2] = core.soup_code(2)
    ticks = np.full(20, -1, np.int32)
    ticks[2] = 1
    s3 = _state(env, [((1, 1), 3), ((2, 1), 0)], held=(core.ONION, core.DISH), objects=objects, ticks=ticks)
    assert verify(s3, jnp.array([I, I])).tolist() == [core.HANDS_FULL, core.SOUP_NOT_READY]
    s4 = _state(env, [((1, 1), 3), ((2, 1), 0)], held=(core.EMPTY, core.ONION), objects=objects, ticks=ticks)
    assert verify(s4, jnp.array([I, I])).tolist() == [core.OK, core.POT_FULL]
    s5 = _state(env, [((3, 2), 1), ((1, 2), 1)], held=(core.ONION, core.DISH))
    assert verify(s5, jnp.array([I, I])).tolist() == [core.WRONG_ITEM, core.HANDS_FULL]
    text = env.violation_text(verify(s5, jnp.array([I, I])), [I, I])
    assert text[0].startswith("Agent0's action interact fails") and "cannot be used" in text[0]
    assert "hands are full" in text[1]


def test_failed_actions_change_nothing_but_orientation(cramped):
    env = cramped.env
    s = env.reset()
    s2, r, done, info = cramped.step(s, jnp.array([5, 0]))   # interact at nothing, walk into a counter
    for f in ("pos", "held", "objects", "cook_tick"):
        assert np.array_equal(np.asarray(getattr(s, f)), np.asarray(getattr(s2, f)))
    assert float(r) == 0.0 and not bool(done) and int(s2.time) == 1


def test_stay_is_a_no_op_with_zero_reward(compiled):
    env = compiled.env
    s = compiled.reset_random(jax.random.key(4))
    s2, r, _, info = compiled.step(s, jnp.array([core.STAY, core.STAY]))
    for f in ("pos", "dir", "held", "objects"):
        assert np.array_equal(np.asarray(getattr(s, f)), np.asarray(getattr(s2, f)))
    assert float(r) == 0.0 and float(np.abs(info["shaped_reward"]).sum()) == 0.0


def test_vmapped_step_matches_single_steps(cramped):
    env = cramped.env
    keys = jax.random.split(jax.random.key(5), 16)
    states = jax.vmap(env.reset_random)(keys)
    actions = jax.random.randint(jax.random.key(6), (16, 2), 0, 6)
    batched = jax.jit(jax.vmap(env.step))(states, actions)
    for k in range(16):
        single = cramped.step(jax.tree.map(lambda x: x[k], states), actions[k])
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(jax.tree.map(lambda x: x[k], batched))):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_features_are_numeric_and_tell_states_apart(cramped):
    env = cramped.env
    states = jax.vmap(env.reset_random)(jax.random.split(jax.random.key(7), 64))
    f = np.asarray(jax.jit(jax.vmap(env.features))(states))
    assert f.dtype == np.float32 and f.shape[0] == 64 and np.isfinite(f).all()
    assert len({row.tobytes() for row in f}) == 64


def test_render_and_gif(tmp_path, cramped):
    env = cramped.env
    a = env.render(env.reset())
    b = env.render(cramped.reset_random(jax.random.key(8)))
    assert a.shape == (4 * 48, 5 * 48, 3) and a.dtype == np.uint8
    assert (a != b).any()
    path = write_gif([a, b], tmp_path / "x.gif")
    from PIL import Image
    with Image.open(path) as im:
        assert im.n_frames == 2
