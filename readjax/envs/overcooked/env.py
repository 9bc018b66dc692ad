"""Overcooked-AI in pure JAX, step for step the game of overcooked_ai (PyPI ``overcooked`` 0.2.1).

One ``step`` does what ``OvercookedGridworld.get_state_transition`` does, in its order:
1. interacts, agent 0 first, each seeing what the earlier ones changed (counters, dispensers,
   pots: add an ingredient, start cooking with an empty-handed interact on a non-empty idle
   pot, take a ready soup with a dish; delivery at the serving window);
2. moves: a move into a non-floor cell only turns the agent; if two agents would end on one
   cell or swap cells, both stay where they were (their new orientations still apply);
3. cooking: every cooking pot's tick advances by one; a soup is ready at ``cook_time``.

Rewards: the team reward is the delivery value (20 for a soup that matches an order, 0 for
any other soup), and ``info["shaped_reward"]`` is overcooked_ai's ``shaped_reward_by_agent``
with its default shaping (3 for an ingredient into a pot, 3 for a useful dish pickup, 5 for
a soup pickup). The paper's task (and our default): soups of 2 onions, cooked 2 steps, success
is one matching soup delivered within the horizon (20 steps on cramped_room, 25 on
forced_coordination), and the episode stops at that delivery.

State layout: cells are flat indices ``y * width + x``; objects on counters and pots are
small integer codes (see ``EMPTY`` .. ``soup_code`` in core.py); a held soup is always a ready soup.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from readjax.envs.overcooked import layouts
from readjax.envs.overcooked.core import (  # noqa: F401  (VIOLATION_NAMES: re-exported)
    ACTION_NAMES, BLOCKED, COLLISION, COUNTER_OCCUPIED, DELIVERY_REWARD, DISH, DISH_PICKUP_REWARD, EMPTY,
    HANDS_FULL, INTERACT, NORTH, NOTHING_THERE, NOTHING_TO_COOK, NOTHING_TO_SERVE, OK, ONION,
    PLACEMENT_IN_POT_REW, POT_FULL, SOUP_BASE, SOUP_NOT_READY, SOUP_PICKUP_REWARD, SOUTH, STAY, TOMATO,
    VIOLATION_NAMES, VIOLATION_TEXT, WEST, WRONG_ITEM, OvercookedParams, OvercookedState, is_soup, soup_code,
    soup_onions, soup_tomatoes)
from readjax.envs.overcooked.expert import expert_action
from readjax.envs.overcooked.render import render
from readjax.envs.overcooked.text import describe, parse


class Overcooked:
    """A layout plus parameters; every method is a pure function of its arguments."""

    def __init__(self, layout: layouts.Layout, params: OvercookedParams = OvercookedParams(), name: str | None = None):
        self.layout = layout
        self.params = params
        self.name = name or f"overcooked/{layout.name}"
        self.agents = tuple(f"Agent{i}" for i in range(layout.n_agents))
        n = layout.n_cells
        t = layout.terrain
        self._terrain = jnp.asarray(t)
        self._cells = jnp.arange(n)
        self._is_pot = jnp.asarray(t == layouts.POT)
        self._is_counter = jnp.asarray(t == layouts.COUNTER)
        self._order = soup_code(params.onions_per_soup)  # the one recipe that earns a reward

    # ------------------------------------------------------------------ contract
    @property
    def n_agents(self) -> int:
        return self.layout.n_agents

    def action_names(self, agent: int | str = 0) -> tuple[str, ...]:
        return ACTION_NAMES

    @property
    def wait_action(self) -> int:
        return STAY

    def reset(self, key: jax.Array | None = None) -> OvercookedState:
        """overcooked_ai's standard start state (deterministic; `key` is accepted for the contract)."""
        n, a = self.layout.n_cells, self.n_agents
        return OvercookedState(
            pos=jnp.asarray(self.layout.start_cells, jnp.int32),
            dir=jnp.zeros(a, jnp.int32),
            held=jnp.zeros(a, jnp.int32),
            objects=jnp.zeros(n, jnp.int32),
            cook_tick=jnp.full(n, -1, jnp.int32),
            time=jnp.zeros((), jnp.int32),
        )

    def reset_random(self, key: jax.Array) -> OvercookedState:
        """A legal state the expert never starts from: each agent on a random free cell of its
        start region, random orientations and held items, pots with onions (idle, cooking or
        ready), and onions, dishes and soups on counters."""
        lay, p = self.layout, self.params
        k_pos, k_dir, k_held, k_pot, k_tick, k_cnt, k_cobj = jax.random.split(key, 7)
        comp = lay.components
        # Distinct cells: shuffle each agent's region with Gumbel noise, earlier agents take theirs first.
        noise = jax.random.uniform(k_pos, (self.n_agents, lay.n_cells))
        pos = []
        for i in range(self.n_agents):
            allowed = jnp.asarray(comp == comp[lay.start_cells[i]])
            for j in pos:
                allowed = allowed & (self._cells != j)
            pos.append(jnp.argmax(jnp.where(allowed, noise[i], -1.0)).astype(jnp.int32))
        pos = jnp.stack(pos)
        dir_ = jax.random.randint(k_dir, (self.n_agents,), 0, 4)
        ready_soup = soup_code(p.onions_per_soup)
        held_choices = jnp.array([EMPTY, EMPTY, ONION, DISH, ready_soup], jnp.int32)
        held = held_choices[jax.random.randint(k_held, (self.n_agents,), 0, 5)]
        # Pots: 0..capacity onions; a non-empty pot is idle, cooking or ready.
        onions = jax.random.randint(k_pot, (lay.n_cells,), 0, p.onions_per_soup + 1)
        stage = jax.random.randint(k_tick, (lay.n_cells,), -1, p.cook_time + 1)
        pot_soup = self._is_pot & (onions > 0)
        objects = jnp.where(pot_soup, soup_code(onions), EMPTY)
        cook_tick = jnp.where(pot_soup, stage, -1)
        # Counters: an item on about a quarter of them.
        counter_items = jnp.array([ONION, ONION, DISH, ready_soup], jnp.int32)
        item = counter_items[jax.random.randint(k_cobj, (lay.n_cells,), 0, 4)]
        put = self._is_counter & (jax.random.uniform(k_cnt, (lay.n_cells,)) < 0.25)
        objects = jnp.where(put, item, objects).astype(jnp.int32)
        return OvercookedState(pos=pos, dir=dir_.astype(jnp.int32), held=held, objects=objects,
                               cook_tick=cook_tick.astype(jnp.int32), time=jnp.zeros((), jnp.int32))

    def step(self, state: OvercookedState, joint_action: jax.Array):
        """Returns (state, reward, done, info) with info = success, shaped_reward (per agent)."""
        new, sparse, shaped, _ = self._transition(state, jnp.asarray(joint_action, jnp.int32))
        reward = sparse.sum()
        success = reward > 0
        done = new.time >= self.params.horizon
        if self.params.stop_on_delivery:
            done = done | success
        info = {"success": success, "shaped_reward": shaped, "sparse_reward": sparse}
        return new, reward, done, info

    def verify(self, state: OvercookedState, joint_action: jax.Array) -> jax.Array:
        """(n_agents,) violation code of each agent's action (OK when it does something)."""
        return self._transition(state, jnp.asarray(joint_action, jnp.int32))[3]

    def violation_text(self, violations, joint_action) -> list[str]:
        """RoCo-style feedback lines for the agents whose actions fail."""
        lines = []
        for i, (v, a) in enumerate(zip(np.asarray(violations).tolist(), np.asarray(joint_action).tolist())):
            if v != OK:
                lines.append(f"Agent{i}'s action {ACTION_NAMES[a]} fails: {VIOLATION_TEXT[v]}.")
        return lines

    def features(self, state: OvercookedState) -> jax.Array:
        """Numeric state vector for the critic: agents' cells, orientations, held items (one-hot),
        per-cell objects (onion / tomato / dish / soup), pot contents and cooking progress, time."""
        n, p = self.layout.n_cells, self.params
        pos = jax.nn.one_hot(state.pos, n)
        dir_ = jax.nn.one_hot(state.dir, 4)
        held = _item_one_hot(state.held)
        obj = _item_one_hot(state.objects)
        cooking = (state.cook_tick >= 0) & self._is_pot
        progress = jnp.where(cooking, (state.cook_tick + 1) / (p.cook_time + 1), 0.0)
        onions = soup_onions(state.objects) / p.onions_per_soup
        pots = jnp.stack([onions, progress], -1)[np.flatnonzero(self.layout.terrain == layouts.POT)]
        return jnp.concatenate([pos.ravel(), dir_.ravel(), held.ravel(), obj.ravel(), pots.ravel(),
                                (state.time / p.horizon)[None]]).astype(jnp.float32)

    # ------------------------------------------------------------------ dynamics
    def _transition(self, state: OvercookedState, a: jax.Array):
        """The transition, written for XLA: masked sums instead of gathers, `where` chains
        instead of `select`, and counts updated arithmetically between the agents, so the
        whole step compiles to a handful of fused loops (this is what makes batch 1 fast).

        Returns (state, sparse reward, shaped reward, violation code), each per agent."""
        p = self.params
        objects, ticks, held = state.objects, state.cook_tick, state.held
        cap, cook_time = p.onions_per_soup, p.cook_time

        # Pot classes are taken once, before any interact (overcooked_ai's get_pot_states).
        pot_soup = self._is_pot & is_soup(objects)
        n_ing = soup_onions(objects) + soup_tomatoes(objects)
        worthy = pot_soup & ((ticks >= 0) | (n_ing < cap))  # ready, cooking or partially full
        n_dish_worthy = worthy.sum()
        dishes_on_counters = (self._is_counter & (objects == DISH)).sum()

        sparse, shaped, violation, new_held = [], [], [], []
        for i in range(self.n_agents):
            act, h = a[i], held[i]
            at, t, o, tick = self._faced(state.pos[i], state.dir[i], objects, ticks)
            does = _interactions(act, h, t, o, tick, p)
            useful_dish = self._useful_dish(i, held, new_held, dishes_on_counters, n_dish_worthy)
            shaped.append(jnp.where(does.add, PLACEMENT_IN_POT_REW, 0.0)
                          + jnp.where(does.take_soup, SOUP_PICKUP_REWARD, 0.0)
                          + jnp.where(does.take_dish & useful_dish, DISH_PICKUP_REWARD, 0.0))
            sparse.append(jnp.where(does.serve & (h == self._order), DELIVERY_REWARD, 0.0))
            h_new, o_new, tick_new = _interact_outcome(does, h, t, o, tick)
            objects = jnp.where(at, o_new, objects)
            ticks = jnp.where(at, tick_new, ticks)
            dishes_on_counters = dishes_on_counters + (does.drop & (h == DISH)) - (does.pickup & (o == DISH))
            new_held.append(h_new)
            violation.append(_interact_violation(does, t, h))

        pos, new_dir, violation = self._moves(state, a, violation)

        # Cooking.
        cook = (ticks >= 0) & (ticks < cook_time)
        ticks = jnp.where(cook, ticks + 1, ticks)
        new = OvercookedState(pos=pos.astype(jnp.int32), dir=new_dir.astype(jnp.int32),
                              held=jnp.stack(new_held).astype(jnp.int32), objects=objects.astype(jnp.int32),
                              cook_tick=ticks.astype(jnp.int32), time=state.time + 1)
        return new, jnp.stack(sparse), jnp.stack(shaped), violation.astype(jnp.int32)

    def _faced(self, pos, dir_, objects, ticks):
        """The cell an agent faces (a one-hot mask) and its terrain, object and cook tick, read with
        one masked sum."""
        facing = pos + _direction_delta(dir_, self.layout.width)
        at = self._cells == facing
        packed = _pick(self._terrain + (objects << 3) + ((ticks + 1) << 8), at)
        return at, packed & 7, (packed >> 3) & 31, (packed >> 8) - 1

    def _useful_dish(self, i, held, new_held, dishes_on_counters, n_dish_worthy):
        """Whether agent `i` taking a dish now earns the shaped reward (overcooked_ai's rule, two
        agents only): no dish on a counter, and fewer dishes held than pots worth one (the agents
        before `i` count with what they hold after their interact)."""
        if self.n_agents == 2 and self.params.shaped_reward:
            others_dish = sum((held[j] == DISH) if j > i else (new_held[j] == DISH)
                              for j in range(self.n_agents) if j != i)
            return (dishes_on_counters == 0) & (others_dish < n_dish_worthy)
        return False

    def _moves(self, state: OvercookedState, a: jax.Array, violation: list):
        """Moves: a move into a non-floor cell only turns the agent; two agents that would end on
        one cell or swap cells both stay. Returns (pos, dir, violation): the interacts' per-agent
        `violation` with the moves' BLOCKED and COLLISION over it."""
        cells, terrain = self._cells, self._terrain
        moving = a < 4
        new_dir = jnp.where(moving, a, state.dir)
        target = state.pos + _direction_delta(a, self.layout.width)
        target_floor = _pick(terrain[None, :], cells[None, :] == target[:, None]) == layouts.FLOOR
        cand = jnp.where(moving & target_floor, target, state.pos)
        collide = jnp.zeros((), bool)
        for i in range(self.n_agents):
            for j in range(i + 1, self.n_agents):
                collide = collide | (cand[i] == cand[j]) | ((cand[i] == state.pos[j]) & (cand[j] == state.pos[i]))
        pos = jnp.where(collide, state.pos, cand)
        violation = jnp.stack(violation)
        # Moving into a non-floor cell still turns the agent (the expert does it to face things);
        # it does nothing only when the agent already faces that way.
        violation = jnp.where(moving & ~target_floor & (state.dir == a), BLOCKED, violation)
        violation = jnp.where(moving & target_floor & collide, COLLISION, violation)
        return pos, new_dir, violation

    # ------------------------------------------------------------------ host-side helpers
    def expert(self, state: OvercookedState) -> jax.Array:
        return expert_action(self, state)

    def describe(self, state: OvercookedState, agent: int | str | None = None) -> str:
        return describe(self, state, agent)

    def parse(self, text: str, agent: int | str | None = None) -> np.ndarray:
        return parse(self, text, agent)

    def render(self, state: OvercookedState, cell_px: int = 48) -> np.ndarray:
        return render(self, state, cell_px)

    def __repr__(self) -> str:
        return f"Overcooked({self.name!r}, {self.params})"


def _direction_delta(direction, width):
    """Flat-cell offset of a move north, south, east, west (anything else: east, unused)."""
    return jnp.where(direction == NORTH, -width, jnp.where(direction == SOUTH, width,
                     jnp.where(direction == WEST, -1, 1)))


def _pick(values, mask):
    """values[index] written as a masked sum over a one-hot mask (fast for small grids)."""
    return jnp.where(mask, values, 0).sum(-1)


class _Interactions(NamedTuple):
    """What one agent's interact does, from what it holds and what it faces (each a bool)."""
    interact: jax.Array
    empty_handed: jax.Array
    o_soup: jax.Array
    h_ingredient: jax.Array
    at_counter: jax.Array
    at_pot: jax.Array
    at_serving: jax.Array
    at_dispenser: jax.Array
    drop: jax.Array
    pickup: jax.Array
    take: jax.Array
    take_dish: jax.Array
    start_cook: jax.Array
    take_soup: jax.Array
    add: jax.Array
    serve: jax.Array


def _interactions(act, h, t, o, tick, p: OvercookedParams) -> _Interactions:
    """Which interact action `act` is, holding `h` and facing terrain `t` with object `o` (cook
    tick `tick`): at most one of drop .. serve holds."""
    interact = act == INTERACT
    empty_handed = h == EMPTY
    o_soup = is_soup(o)
    o_ready = o_soup & (tick >= p.cook_time)
    o_idle = o_soup & (tick < 0)
    o_full = o_soup & (~o_idle | (soup_onions(o) + soup_tomatoes(o) >= p.onions_per_soup))
    h_ingredient = (h == ONION) | (h == TOMATO)

    at_counter, at_pot, at_serving = t == layouts.COUNTER, t == layouts.POT, t == layouts.SERVING
    at_dispenser = ((t == layouts.ONION_DISPENSER) | (t == layouts.TOMATO_DISPENSER)
                    | (t == layouts.DISH_DISPENSER))
    drop = interact & at_counter & ~empty_handed & (o == EMPTY)
    pickup = interact & at_counter & empty_handed & (o != EMPTY)
    take = interact & at_dispenser & empty_handed
    take_dish = take & (t == layouts.DISH_DISPENSER)
    start_cook = interact & at_pot & empty_handed & o_idle
    take_soup = interact & at_pot & (h == DISH) & o_ready
    add = interact & at_pot & h_ingredient & ~o_full
    serve = interact & at_serving & is_soup(h)
    return _Interactions(interact, empty_handed, o_soup, h_ingredient, at_counter, at_pot, at_serving, at_dispenser,
                         drop, pickup, take, take_dish, start_cook, take_soup, add, serve)


def _interact_outcome(does: _Interactions, h, t, o, tick):
    """(held, faced object, faced cook tick) after the interact."""
    dispensed = jnp.where(t == layouts.ONION_DISPENSER, ONION,
                          jnp.where(t == layouts.TOMATO_DISPENSER, TOMATO, DISH))
    added = jnp.where(does.o_soup, o, SOUP_BASE) + jnp.where(h == ONION, 1, 4)
    h_new = jnp.where(does.drop | does.add | does.serve, EMPTY,
                      jnp.where(does.pickup | does.take_soup, o, jnp.where(does.take, dispensed, h)))
    o_new = jnp.where(does.drop, h, jnp.where(does.pickup | does.take_soup, EMPTY, jnp.where(does.add, added, o)))
    tick_new = jnp.where(does.start_cook, 0, jnp.where(does.take_soup, -1, tick))
    return h_new, o_new, tick_new


def _interact_violation(does: _Interactions, t, h):
    """Why an interact failed, for verify (OK for a move or an interact that did something;
    moves are checked in `_moves`)."""
    did = does.drop | does.pickup | does.take | does.start_cook | does.take_soup | does.add | does.serve
    at_pot, empty_handed = does.at_pot, does.empty_handed
    v = jnp.where(at_pot & does.h_ingredient, POT_FULL,
                  jnp.where(at_pot & (h == DISH), SOUP_NOT_READY, WRONG_ITEM))
    v = jnp.where(at_pot & empty_handed, NOTHING_TO_COOK, v)
    v = jnp.where(does.at_serving & empty_handed, NOTHING_TO_SERVE, v)
    v = jnp.where(does.at_dispenser, HANDS_FULL, v)
    v = jnp.where(does.at_counter, jnp.where(empty_handed, NOTHING_THERE, COUNTER_OCCUPIED), v)
    v = jnp.where(t == layouts.FLOOR, NOTHING_THERE, v)
    return jnp.where(~does.interact | did, OK, v)


def _item_one_hot(code):
    return jnp.stack([code == ONION, code == TOMATO, code == DISH, is_soup(code)], -1).astype(jnp.float32)


DEFAULT_HORIZON = {"cramped_room": 20, "forced_coordination": 25}


def make(layout: str | layouts.Layout, **overrides: Any) -> Overcooked:
    """`readjax.envs.make("overcooked/<layout>", ...)` lands here."""
    lay = layouts.LAYOUTS[layout] if isinstance(layout, str) else layout
    defaults = {"horizon": DEFAULT_HORIZON.get(lay.name, 400)}
    fields = {f.name for f in dataclasses.fields(OvercookedParams)}
    unknown = set(overrides) - fields
    if unknown:
        raise TypeError(f"unknown Overcooked parameter(s) {sorted(unknown)}; valid: {sorted(fields)}")
    return Overcooked(lay, OvercookedParams(**{**defaults, **overrides}))
