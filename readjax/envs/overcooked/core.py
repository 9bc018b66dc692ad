"""What the Overcooked modules share: object codes, action ids, rewards, parameters, the state
and the violation codes of `verify`.

`env` (the dynamics), `expert`, `text` and `render` all import this module (and `layouts`);
none of them imports `env`, so there is no import circle: they name the task's type as `Game`.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Protocol

import jax
import jax.numpy as jnp
from flax import struct

if TYPE_CHECKING:
    from readjax.envs.overcooked import layouts

# Object codes. A soup with `o` onions and `t` tomatoes is SOUP_BASE + o + 4 * t (o, t <= 3).
EMPTY, ONION, TOMATO, DISH = 0, 1, 2, 3
SOUP_BASE = 4

# Action ids in overcooked_ai's Action.ALL_ACTIONS order.
NORTH, SOUTH, EAST, WEST, STAY, INTERACT = range(6)
ACTION_NAMES = ("north", "south", "east", "west", "stay", "interact")

# Default reward shaping of overcooked_ai (BASE_REW_SHAPING_PARAMS).
PLACEMENT_IN_POT_REW, DISH_PICKUP_REWARD, SOUP_PICKUP_REWARD = 3.0, 3.0, 5.0
DELIVERY_REWARD = 20.0


def soup_code(onions, tomatoes=0):
    return SOUP_BASE + onions + 4 * tomatoes


def is_soup(code):
    return code >= SOUP_BASE


def soup_onions(code):
    return jnp.where(is_soup(code), (code - SOUP_BASE) % 4, 0)


def soup_tomatoes(code):
    return jnp.where(is_soup(code), (code - SOUP_BASE) // 4, 0)


def soup_ingredients(code: int) -> tuple[int, int]:
    """(onions, tomatoes) of a soup code, as host integers (for text and images)."""
    return (code - SOUP_BASE) % 4, (code - SOUP_BASE) // 4


@dataclasses.dataclass(frozen=True)
class OvercookedParams:
    """Game parameters; the defaults are the ReAd paper's (horizon is set per layout)."""

    onions_per_soup: int = 2       # the order, and the pot's capacity (overcooked_ai's max_num_ingredients)
    cook_time: int = 2
    horizon: int = 20
    stop_on_delivery: bool = True  # done at the first rewarded delivery (the paper's success)
    shaped_reward: bool = True     # compute info["shaped_reward"]

    def __post_init__(self):
        if not 1 <= self.onions_per_soup <= 3:
            raise ValueError(f"onions_per_soup must be 1..3 (overcooked_ai's limit), got {self.onions_per_soup}")
        if self.cook_time < 1 or self.horizon < 1:
            raise ValueError("cook_time and horizon must be positive")


class Game(Protocol):
    """What `expert`, `text` and `render` read of an Overcooked task (env.Overcooked is one)."""

    agents: tuple[str, ...]
    layout: layouts.Layout
    params: OvercookedParams

    @property
    def n_agents(self) -> int: ...


@struct.dataclass
class OvercookedState:
    pos: jax.Array        # (n_agents,) flat cell
    dir: jax.Array        # (n_agents,) 0..3: north, south, east, west
    held: jax.Array       # (n_agents,) object code
    objects: jax.Array    # (n_cells,) object code on counters and pots
    cook_tick: jax.Array  # (n_cells,) pots: -1 idle, else ticks cooked; -1 elsewhere
    time: jax.Array       # () steps taken


# Violation codes of `verify`, one per agent.
OK, BLOCKED, COLLISION, NOTHING_THERE, HANDS_FULL, COUNTER_OCCUPIED, POT_FULL, SOUP_NOT_READY, \
    NOTHING_TO_COOK, NOTHING_TO_SERVE, WRONG_ITEM = range(11)
VIOLATION_NAMES = ("ok", "blocked", "collision", "nothing_there", "hands_full", "counter_occupied",
                   "pot_full", "soup_not_ready", "nothing_to_cook", "nothing_to_serve", "wrong_item")
VIOLATION_TEXT = {
    BLOCKED: "the cell in that direction is not floor and the agent already faces it, so nothing happens",
    COLLISION: "the agents would end on the same cell or swap cells, so neither moves",
    NOTHING_THERE: "there is nothing to interact with in front of the agent",
    HANDS_FULL: "the agent's hands are full, it cannot pick up another item",
    COUNTER_OCCUPIED: "the counter in front of the agent is occupied",
    POT_FULL: "the pot is full or already cooking",
    SOUP_NOT_READY: "the soup in the pot is not ready",
    NOTHING_TO_COOK: "the pot cannot start cooking (it is empty, cooking or done)",
    NOTHING_TO_SERVE: "the agent holds no soup to serve",
    WRONG_ITEM: "the item the agent holds cannot be used there",
}
