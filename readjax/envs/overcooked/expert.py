"""A jittable scripted expert for both agents, for any layout.

Each step every agent picks a subgoal from the state alone (no memory), in priority order:
deliver a held soup; start cooking a full pot; fetch the onions the target pot still needs
(agents claim them in index order so two agents don't fetch the same one); fetch a dish
once the onions are covered; carry what it holds to where it is used. Where its region
cannot reach the destination (forced_coordination's split kitchen) it drops the item on a
counter shared with the other region, and the other agent picks it up from there.

Navigation is a breadth-first distance field computed in JAX over the grid, with the other
agents' cells as obstacles (falling back to a free grid when they block every path). At a
cell next to the subgoal the agent turns to face it, then interacts.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from readjax.envs.overcooked import core, layouts

_BIG = layouts.UNREACHABLE


class _Tiles(NamedTuple):
    """The layout's tiles by kind, as masks over the cells, and its regions."""
    pot: jax.Array
    counter: jax.Array
    serve: jax.Array
    onion_disp: jax.Array
    dish_disp: jax.Array
    comp: jax.Array          # each cell's region (connected floor), 0 off the floor
    reach: jax.Array         # (regions, cells) the tiles a region can face


class _Kitchen(NamedTuple):
    """What every agent reads off the state: the pots, the target pot and what it still needs."""
    obj: jax.Array
    held: jax.Array
    ready: jax.Array
    cooking: jax.Array
    idle_full: jax.Array
    open_pot: jax.Array
    empty_counter: jax.Array
    target_pot: jax.Array
    onions_short: jax.Array
    held_onions: jax.Array
    held_dishes: jax.Array
    dish_wanted: jax.Array


def expert_action(env: core.Game, state: core.OvercookedState) -> jax.Array:
    """(n_agents,) action ids of the expert in `state`: read the kitchen, take each agent's view,
    allocate the jobs, choose each agent's subgoal, then move towards it."""
    lay = env.layout
    tiles = _tiles(lay)
    kitchen = _kitchen(env, state, tiles)
    n_agents, cells = env.n_agents, jnp.arange(lay.n_cells)
    reaches = [tiles.reach[tiles.comp[state.pos[i]]] for i in range(n_agents)]
    blocked = [_others_mask(state.pos, i, cells) for i in range(n_agents)]
    free = jnp.zeros(lay.n_cells, bool)
    tile_dist = jnp.asarray(lay.tile_distance)
    view = [_agent_view(tiles, kitchen, state, tile_dist, reaches, i) for i in range(n_agents)]
    cook, fetch_onion, fetch_dish = _allocate(view)
    for i, v in enumerate(view):
        v["target"], v["wait"], v["idle"] = _subgoal(lay, tiles, kitchen, state, tile_dist, cells, v, i,
                                                     cook[i], fetch_onion[i], fetch_dish[i])
    return _moves(lay, state, view, blocked, free)


def _tiles(lay: layouts.Layout) -> _Tiles:
    t = lay.terrain
    is_pot, is_counter = jnp.asarray(t == layouts.POT), jnp.asarray(t == layouts.COUNTER)
    is_serve = jnp.asarray(t == layouts.SERVING)
    is_onion_disp, is_dish_disp = jnp.asarray(t == layouts.ONION_DISPENSER), jnp.asarray(t == layouts.DISH_DISPENSER)
    comp, reach = jnp.asarray(np.maximum(lay.components, 0)), jnp.asarray(lay.reach)
    return _Tiles(is_pot, is_counter, is_serve, is_onion_disp, is_dish_disp, comp, reach)


def _kitchen(env: core.Game, state: core.OvercookedState, tiles: _Tiles) -> _Kitchen:
    """The pots' states; the pot to finish first (ready > cooking > the idle pot with the most
    onions), the onions it still needs and whether a dish is wanted for it."""
    lay, cap = env.layout, env.params.onions_per_soup
    is_pot, is_counter = tiles.pot, tiles.counter
    obj, ticks, held = state.objects, state.cook_tick, state.held
    soup = is_pot & core.is_soup(obj)
    n_ing = core.soup_onions(obj) + core.soup_tomatoes(obj)
    ready = soup & (ticks >= env.params.cook_time)
    cooking = soup & (ticks >= 0) & ~ready
    idle_full = soup & (ticks < 0) & (n_ing >= cap)
    open_pot = is_pot & ~(soup & ((ticks >= 0) | (n_ing >= cap)))
    empty_counter = is_counter & (obj == core.EMPTY)

    score = jnp.where(is_pot, 1 + n_ing + 10 * (idle_full | cooking) + 20 * ready, 0)
    target_pot = jnp.arange(lay.n_cells) == jnp.argmax(score)
    target_idle = ~(target_pot & (cooking | ready)).any()
    onions_short = jnp.where(target_idle, cap - (n_ing * target_pot).sum(), 0)
    held_onions, held_dishes = (held == core.ONION).sum(), ((held == core.DISH) | core.is_soup(held)).sum()
    reachable = tiles.reach[tiles.comp[state.pos]].any(0)     # tiles some agent can face
    counter_onions = (reachable & is_counter & (obj == core.ONION)).sum()
    pot_started = (target_pot & (n_ing > 0)).any()
    covered = onions_short - held_onions - counter_onions <= 0
    dish_wanted = (target_pot & (cooking | ready)).any() | (pot_started & covered)
    return _Kitchen(obj, held, ready, cooking, idle_full, open_pot, empty_counter, target_pot, onions_short,
                    held_onions, held_dishes, dish_wanted)


def _agent_view(tiles: _Tiles, k: _Kitchen, state: core.OvercookedState, tile_dist, reaches, i: int) -> dict:
    """Agent `i`'s own view: what it could fetch, how far, what else it must do."""
    obj = k.obj
    mine = reaches[i]
    others = _union([reaches[j] for j in range(len(reaches)) if j != i], mine)
    can_pot, can_serve = (mine & tiles.pot).any(), (mine & tiles.serve).any()
    onion_src = mine & (tiles.onion_disp | (can_pot & tiles.counter & (obj == core.ONION)))
    dish_src = mine & (tiles.dish_disp | (can_pot & tiles.counter & (obj == core.DISH)))
    counter_soup = mine & tiles.counter & core.is_soup(obj) & can_serve
    busy = (k.held[i] != core.EMPTY) | counter_soup.any()
    d_cook = jnp.where(mine & k.idle_full, tile_dist[state.pos[i]], _BIG).min()
    # Items already handed over count as supplied for an agent that cannot use them itself.
    handed = mine & others & tiles.counter
    onion_gap = k.onions_short - k.held_onions - jnp.where(can_pot, 0, (handed & (obj == core.ONION)).sum())
    handed_dishes = (handed & ((obj == core.DISH) | core.is_soup(obj))).sum()
    dish_gap = k.dish_wanted & (k.held_dishes + jnp.where(can_pot, 0, handed_dishes) == 0)
    d_onion = jnp.where(onion_src, tile_dist[state.pos[i]], _BIG).min()
    d_dish = jnp.where(dish_src, tile_dist[state.pos[i]], _BIG).min()
    return dict(mine=mine, others=others, can_pot=can_pot, can_serve=can_serve, onion_src=onion_src,
                dish_src=dish_src, counter_soup=counter_soup, d_cook=d_cook, cook_ok=~busy & (d_cook < _BIG),
                onion_ok=~busy & (onion_gap > 0) & (d_onion < _BIG), onion_gap=onion_gap,
                d_onion=d_onion, d_dish=d_dish, dish_ok=~busy & dish_gap & (d_dish < _BIG))


def _allocate(view: list[dict]):
    """Who does which job: the closest free agent starts a full pot, the closest others fetch the
    missing onions, then the closest remaining one a dish (each a list of per-agent flags; an
    agent's onion_ok / dish_ok in `view` lose the jobs it was given before)."""
    cook = [v["cook_ok"] & (_closer_count(view, i, "cook_ok", "d_cook") == 0) for i, v in enumerate(view)]
    for i, v in enumerate(view):
        v["onion_ok"] = v["onion_ok"] & ~cook[i]
    fetch_onion = [v["onion_ok"] & (_closer_count(view, i, "onion_ok", "d_onion") < v["onion_gap"])
                   for i, v in enumerate(view)]
    for i, v in enumerate(view):
        v["dish_ok"] = v["dish_ok"] & ~fetch_onion[i] & ~cook[i]
    fetch_dish = [v["dish_ok"] & (_closer_count(view, i, "dish_ok", "d_dish") == 0) for i, v in enumerate(view)]
    return cook, fetch_onion, fetch_dish


def _subgoal(lay, tiles: _Tiles, k: _Kitchen, state, tile_dist, cells, v: dict, i: int, cook, fetch_onion,
             fetch_dish):
    """Agent `i`'s subgoal from what it holds: (target tiles, whether to wait there instead of
    interacting, whether it has nothing to do), the first option that applies."""
    mine, others, can_pot, can_serve = v["mine"], v["others"], v["can_pot"], v["can_serve"]
    empty_counter = k.empty_counter
    others_pot = (others & tiles.pot).any() & (others != mine).any()
    # Hand-overs go to the empty shared counter closest to both sides, so that the giver
    # and the taker head for the same one.
    split = (others != mine).any()
    shared = empty_counter & mine & others & split
    both = tile_dist[state.pos[i]] + _min_over_others(tile_dist, state.pos, i)
    handover = cells == jnp.argmin(jnp.where(shared, both, 4 * _BIG))
    drop_spot = jnp.where(shared.any(), handover, empty_counter & mine)
    h = k.held[i]
    waiting = (v["onion_gap"] > 0) | k.dish_wanted
    handover = handover & shared.any()
    empty_choice = [
        (v["counter_soup"].any(), v["counter_soup"], False),
        (cook, mine & k.idle_full, False),
        (fetch_onion, v["onion_src"], False),
        (fetch_dish, v["dish_src"], False),
        (waiting & handover.any(), handover, True),
    ]
    # Holding an onion: into an open pot (the target first), else hand it over.
    pot_for_onion = jnp.where((k.target_pot & k.open_pot & mine).any(), k.target_pot, k.open_pot & mine)
    # Holding a dish: to a ready pot, else a cooking one; else free the hands or wait.
    dish_pot = jnp.where((mine & k.ready).any(), mine & k.ready, mine & k.cooking)
    must_free = can_pot & ((mine & k.idle_full).any() | (~others_pot & (k.onions_short > k.held_onions)))
    holding_onion = [(pot_for_onion.any(), pot_for_onion, False), (True, drop_spot, False)]
    holding_dish = [(dish_pot.any(), dish_pot, False), (must_free | ~can_pot, drop_spot, False),
                    (True, mine & k.target_pot, True)]
    holding_soup = [(can_serve, mine & tiles.serve, False), (True, drop_spot, False)]
    holding_other = [(True, empty_counter & mine, False)]
    is_empty, is_onion, is_dish, is_soup = h == core.EMPTY, h == core.ONION, h == core.DISH, core.is_soup(h)
    branches = [(is_empty, empty_choice), (is_onion, holding_onion), (is_dish, holding_dish),
                (is_soup, holding_soup), (~(is_empty | is_onion | is_dish | is_soup), holding_other)]
    conds, targets, waits = [], [], []
    for branch_cond, options in branches:
        for cond, target, wait in options:
            conds.append(branch_cond & cond)
            targets.append(jnp.broadcast_to(target, (lay.n_cells,)))
            waits.append(wait)
    chosen = jnp.argmax(jnp.stack(conds + [jnp.asarray(True)]))
    return (jnp.stack(targets + [jnp.zeros(lay.n_cells, bool)])[chosen], jnp.asarray(waits + [True])[chosen],
            chosen == len(conds))


def _moves(lay, state, view: list[dict], blocked, free) -> jax.Array:
    """Each agent's action towards its subgoal; an agent with nothing to do steps off another
    agent's shortest path to its goal, and of two agents heading for one cell (or swapping) the
    later one yields."""
    n_agents = len(view)
    fields = [distance_field(lay, v["target"], free) for v in view]
    walk = jnp.asarray(lay.walk_distance)
    nbs = jnp.asarray(lay.neighbor)
    floor = jnp.asarray(lay.terrain == layouts.FLOOR)
    moves_to, actions = [], []
    for i, v in enumerate(view):
        action = _navigate(lay, v["target"], v["wait"], state.pos[i], state.dir[i], blocked[i])
        nb = nbs[state.pos[i]]
        open_nb = floor[nb] & ~blocked[i][nb]
        in_way, off_path = jnp.zeros((), bool), open_nb
        for j in range(n_agents):
            if j != i:
                on_path = lambda c: fields[j][c] + walk[state.pos[j], c] <= fields[j][state.pos[j]]  # noqa: E731
                in_way = in_way | (~view[j]["idle"] & on_path(state.pos[i]) & (fields[j][state.pos[j]] < _BIG))
                off_path = off_path & ~on_path(nb)
        aside = jnp.argmax(jnp.where(off_path, 2, jnp.where(open_nb, 1, 0)))
        action = jnp.where(v["idle"] & in_way & open_nb.any(), aside, action)
        dest = jnp.where(action < 4, nbs[state.pos[i], jnp.clip(action, 0, 3)], state.pos[i])
        dest = jnp.where(floor[dest], dest, state.pos[i])
        for j, dest_j in enumerate(moves_to):
            clash = (dest != state.pos[i]) & ((dest == dest_j) | ((dest == state.pos[j]) & (dest_j == state.pos[i])))
            action = jnp.where(clash, core.STAY, action)
            dest = jnp.where(clash, state.pos[i], dest)
        moves_to.append(dest)
        actions.append(action)
    return jnp.stack(actions).astype(jnp.int32)


def _others_mask(pos, i, cells):
    mask = jnp.zeros(cells.shape, bool)
    for j in range(pos.shape[0]):
        if j != i:
            mask = mask | (cells == pos[j])
    return mask


def _min_over_others(tile_dist, pos, i):
    out = jnp.full(tile_dist.shape[1], 2 * _BIG, jnp.int32)
    for j in range(pos.shape[0]):
        if j != i:
            out = jnp.minimum(out, tile_dist[pos[j]])
    return out


def _union(masks, like):
    out = jnp.zeros_like(like)
    for m in masks:
        out = out | m
    return out


def _closer_count(view, i, ok, dist):
    """How many other eligible agents of the same kind (pot-reaching or not: they fetch from
    different sources) are closer; ties go to the lower index."""
    count = 0
    for j, v in enumerate(view):
        if j != i:
            closer = v["can_pot"] == view[i]["can_pot"]
            closer = closer & ((v[dist] < view[i][dist]) | ((v[dist] == view[i][dist]) & (j < i)))
            count = count + (v[ok] & closer)
    return count


def distance_field(lay: layouts.Layout, target: jax.Array, blocked: jax.Array) -> jax.Array:
    """Steps from every floor cell to a free cell next to any `target` tile (_BIG if none)."""
    nb = jnp.asarray(lay.neighbor)
    free = jnp.asarray(lay.terrain == layouts.FLOOR) & ~blocked
    goal = free & target[nb].any(-1)
    dist = jnp.where(goal, 0, _BIG)

    def relax(d, _):
        best = jnp.min(d[nb], axis=-1) + 1
        return jnp.where(free, jnp.minimum(d, best), _BIG), None

    return jax.lax.scan(relax, dist, None, length=int((lay.terrain == layouts.FLOOR).sum()))[0]


def _navigate(lay, target, wait, pos, dir_, blocked):
    nb = jnp.asarray(lay.neighbor)
    floor = jnp.asarray(lay.terrain == layouts.FLOOR)
    faces_target = target[nb[pos]]                       # (4,) which directions face a target tile
    at_goal = faces_target.any()
    face = jnp.argmax(faces_target)
    here = jnp.where(dir_ == face, jnp.where(wait, core.STAY, core.INTERACT), face)

    def step_towards(dist):
        d = jnp.where(floor[nb[pos]], dist[nb[pos]], _BIG)
        return jnp.argmin(d), d.min() < _BIG

    move, ok = step_towards(distance_field(lay, target, blocked))
    free_move, free_ok = step_towards(distance_field(lay, target, jnp.zeros_like(blocked)))
    travel = jnp.where(ok, move, jnp.where(free_ok, free_move, core.STAY))
    return jnp.where(at_goal, here, travel)
