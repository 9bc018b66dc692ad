"""Overcooked state as text for LLMs (the ReAd paper's format) and the parser of their answers.

Coordinates in the text are (row, col), as in the paper's prompts ("Agent0 local: (1, 3)").
Grid cells follow overcooked_ai's state_string: ``X`` counter, ``P`` pot, ``O`` onions,
``D`` dishes, ``S`` serving window; an agent is its facing arrow and index (``↑0``); an item
on a counter or in a hand is appended (``o`` onion, ``t`` tomato, ``d`` dish, ``{øø✓`` a soup
of two onions, ready; ``{øø1`` cooking for 1 step).
"""

from __future__ import annotations

import numpy as np

from readjax.envs import plan_text
from readjax.envs.errors import ParseError
from readjax.envs.overcooked import core, layouts

ARROWS = ("↑", "↓", "→", "←")
_ITEM_WORDS = {core.EMPTY: "nothing", core.ONION: "onion", core.TOMATO: "tomato", core.DISH: "dish"}


def _soup_str(code: int, tick: int, cook_time: int) -> str:
    onions, tomatoes = core.soup_ingredients(code)
    s = "{" + "ø" * onions + "†" * tomatoes
    if tick >= cook_time:
        return s + "✓"
    return s + (str(tick) if tick >= 0 else "")


def _item_str(code: int) -> str:
    return {core.ONION: "o", core.TOMATO: "t", core.DISH: "d"}.get(code, "")


def item_words(code: int) -> str:
    """What a hand or counter holds, in words ("soup (2 onions)")."""
    code = int(code)
    if core.is_soup(code):
        onions, tomatoes = core.soup_ingredients(code)
        parts = [f"{onions} onion{'s' * (onions != 1)}"] + ([f"{tomatoes} tomatoes"] if tomatoes else [])
        return f"soup ({', '.join(parts)})"
    return _ITEM_WORDS[code]


def _rc(lay: layouts.Layout, cell) -> str:
    x, y = lay.xy(int(cell))
    return f"({y}, {x})"


def grid_text(env: core.Game, state) -> str:
    lay, ct = env.layout, env.params.cook_time
    pos, dirs, held = (np.asarray(x).tolist() for x in (state.pos, state.dir, state.held))
    objects, ticks = np.asarray(state.objects), np.asarray(state.cook_tick)
    rows = []
    for y in range(lay.height):
        cells = []
        for x in range(lay.width):
            c = lay.cell(x, y)
            if c in pos:
                i = pos.index(c)
                s = ARROWS[dirs[i]] + str(i)
                h = held[i]
                s += _soup_str(h, ct, ct) if core.is_soup(h) else _item_str(h)
            else:
                s = layouts.TERRAIN_TO_CHAR[int(lay.terrain[c])]
                o = int(objects[c])
                if core.is_soup(o):
                    s += _soup_str(o, int(ticks[c]) if lay.terrain[c] == layouts.POT else ct, ct)
                else:
                    s += _item_str(o)
            cells.append(s.ljust(6))
        rows.append(" ".join(cells).rstrip())
    return "\n".join(rows)


def describe(env: core.Game, state, agent: int | str | None = None) -> str:
    """The state in the paper's format; with `agent`, the same facts with that agent's own line first."""
    lay, p = env.layout, env.params
    objects, ticks = np.asarray(state.objects), np.asarray(state.cook_tick)
    lines = [grid_text(env, state)]
    for c in lay.cells_of(layouts.POT):
        o, tick = int(objects[c]), int(ticks[c])
        n = core.soup_ingredients(o)[0] if core.is_soup(o) else 0
        if not core.is_soup(o) or tick < 0:
            status = "soup has not yet begun to cook"
        elif tick >= p.cook_time:
            status = "the soup is ready"
        else:
            status = f"the soup has cooked for {tick} of {p.cook_time} time steps"
        lines.append(f"Cook station local: {_rc(lay, c)}, there are {n} onions on it, {status}")
    lines.append("Onions local: " + " ".join(_rc(lay, c) for c in lay.cells_of(layouts.ONION_DISPENSER)))
    if len(lay.cells_of(layouts.TOMATO_DISPENSER)):
        lines.append("Tomatoes local: " + " ".join(_rc(lay, c) for c in lay.cells_of(layouts.TOMATO_DISPENSER)))
    lines.append("Dishes local: " + " ".join(_rc(lay, c) for c in lay.cells_of(layouts.DISH_DISPENSER)))
    lines.append("Server desk local: " + " ".join(_rc(lay, c) for c in lay.cells_of(layouts.SERVING)))
    on_tables = [f"{item_words(objects[c])} at {_rc(lay, c)}" for c in lay.cells_of(layouts.COUNTER) if objects[c]]
    lines.append("Items on tables: " + (", ".join(on_tables) if on_tables else "none"))
    agent_lines = [
        f"{name} local: {_rc(lay, c)}, direction: {layouts.DIRECTION_NAMES[d]}, hold: {item_words(h)}"
        for name, c, d, h in zip(env.agents, np.asarray(state.pos), np.asarray(state.dir), np.asarray(state.held))]
    if agent is not None:
        i = agent_index(env, agent)
        agent_lines.insert(0, agent_lines.pop(i).replace(env.agents[i], f"You are {env.agents[i]}:", 1)
                           .replace(": local:", ", local:"))
    lines += agent_lines
    lines.append(f"Time step: {int(state.time)} of {p.horizon}")
    return "\n".join(lines)


def agent_index(env: core.Game, agent: int | str) -> int:
    return plan_text.agent_index(env.agents, agent)


def parse(env: core.Game, text, agent: int | str | None = None):
    """Read lines ``NAME <agent> ACTION <action>`` (other lines are ignored).

    Returns the joint action (one id per agent), or with `agent` that agent's single action id.
    Raises ParseError, and only ParseError, saying what is wrong.
    """
    def action(i: int, words: str) -> int:
        name = words.strip(".,;").lower()
        if name not in core.ACTION_NAMES:
            raise ParseError(f"unknown action {name!r} for {env.agents[i]}; "
                             f"the actions are {', '.join(core.ACTION_NAMES)}")
        return core.ACTION_NAMES.index(name)

    return plan_text.parse_plan(text, env.agents, action, agent, example="north")
