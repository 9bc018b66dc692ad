"""Overcooked-AI (cramped_room, forced_coordination, any overcooked_ai grid) in pure JAX."""

from readjax.envs.overcooked.env import (ACTION_NAMES, Overcooked, OvercookedParams, OvercookedState,
                                         VIOLATION_NAMES, make)
from readjax.envs.overcooked.layouts import CRAMPED_ROOM, FORCED_COORDINATION, LAYOUTS, Layout, LayoutError

__all__ = ["ACTION_NAMES", "CRAMPED_ROOM", "FORCED_COORDINATION", "LAYOUTS", "Layout", "LayoutError",
           "Overcooked", "OvercookedParams", "OvercookedState", "VIOLATION_NAMES", "make"]
