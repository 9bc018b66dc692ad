"""Bridge between readjax's Overcooked state and the reference overcooked_ai package (tests only).

overcooked_ai configures its Recipe class globally when a gridworld is built, so build the
reference mdp with `reference_mdp` right before stepping it.
"""

from __future__ import annotations

import numpy as np
from overcooked.mdp.actions import Action, Direction
from overcooked.mdp.overcooked_mdp import ObjectState, OvercookedGridworld, OvercookedState, PlayerState, SoupState

from readjax.envs.overcooked import Overcooked, core


def reference_mdp(env: Overcooked) -> OvercookedGridworld:
    """The overcooked_ai gridworld with the same layout, recipe and cook time as `env`."""
    p = env.params
    kwargs = {}
    if not (p.onions_per_soup == 3 and p.cook_time == 20):  # else: overcooked_ai's own defaults
        kwargs = dict(cook_time=p.cook_time, max_num_ingredients=p.onions_per_soup,
                      start_all_orders=[{"ingredients": ["onion"] * p.onions_per_soup}])
    return OvercookedGridworld.from_layout_name(env.layout.name, **kwargs)


def _object(code: int, xy, tick: int | None = None):
    if code == core.ONION:
        return ObjectState("onion", xy)
    if code == core.TOMATO:
        return ObjectState("tomato", xy)
    if code == core.DISH:
        return ObjectState("dish", xy)
    onions, tomatoes = (code - core.SOUP_BASE) % 4, (code - core.SOUP_BASE) // 4
    if tick is None:  # held or on a counter: always a ready soup
        return SoupState.get_soup(xy, num_onions=onions, num_tomatoes=tomatoes, finished=True)
    return SoupState.get_soup(xy, num_onions=onions, num_tomatoes=tomatoes, cooking_tick=tick)


def to_reference(env: Overcooked, mdp: OvercookedGridworld, state) -> OvercookedState:
    lay = env.layout
    pos, dirs, held = (np.asarray(x) for x in (state.pos, state.dir, state.held))
    objects, ticks = np.asarray(state.objects), np.asarray(state.cook_tick)
    players = []
    for c, d, h in zip(pos, dirs, held):
        xy = lay.xy(c)
        players.append(PlayerState(xy, Direction.ALL_DIRECTIONS[d], None if h == core.EMPTY else _object(h, xy)))
    objs = {}
    for c in np.flatnonzero(objects):
        xy = lay.xy(c)
        objs[xy] = _object(int(objects[c]), xy, int(ticks[c]) if lay.terrain[c] == 5 else None)
    return OvercookedState(players, objs, bonus_orders=[], all_orders=mdp.start_all_orders,
                           timestep=int(state.time))


def _code(obj) -> int:
    if obj is None:
        return core.EMPTY
    if obj.name == "soup":
        ing = obj.ingredients
        return core.soup_code(ing.count("onion"), ing.count("tomato"))
    return {"onion": core.ONION, "tomato": core.TOMATO, "dish": core.DISH}[obj.name]


def from_reference(env: Overcooked, ref: OvercookedState) -> dict[str, np.ndarray]:
    """The reference state as readjax's arrays (cook ticks only at pots)."""
    lay = env.layout
    objects = np.zeros(lay.n_cells, np.int32)
    ticks = np.full(lay.n_cells, -1, np.int32)
    for (x, y), obj in ref.objects.items():
        c = lay.cell(x, y)
        objects[c] = _code(obj)
        if lay.terrain[c] == 5:
            ticks[c] = obj._cooking_tick
        elif obj.name == "soup":
            assert obj.is_ready, "a soup off the pot must be ready"
    return dict(
        pos=np.array([lay.cell(*p.position) for p in ref.players], np.int32),
        dir=np.array([Direction.DIRECTION_TO_INDEX[p.orientation] for p in ref.players], np.int32),
        held=np.array([_code(p.held_object) for p in ref.players], np.int32),
        objects=objects, cook_tick=ticks, time=np.int32(ref.timestep))


def step_reference(mdp, ref_state, joint_action):
    """One reference transition; returns (state, sparse per agent, shaped per agent)."""
    actions = tuple(Action.INDEX_TO_ACTION[int(a)] for a in joint_action)
    new, info = mdp.get_state_transition(ref_state, actions)
    return new, np.array(info["sparse_reward_by_agent"], float), np.array(info["shaped_reward_by_agent"], float)
