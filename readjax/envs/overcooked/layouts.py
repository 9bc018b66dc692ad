"""Overcooked-AI kitchen layouts and the parser for overcooked_ai's grid format.

A layout is static: numpy arrays that become constants inside jitted code. Cells are
addressed by a flat index ``y * width + x``; text shown to LLMs uses (row, col) = (y, x),
as the ReAd paper's prompts do.

Grid characters (overcooked_ai's): ``X`` counter, ``O`` onion dispenser, ``T`` tomato
dispenser, ``D`` dish dispenser, ``P`` pot, ``S`` serving window, space floor, digits
``1``..``9`` the players' start cells (player k+1 is agent k). Every player starts facing
north, as in overcooked_ai's standard start state.
"""

from __future__ import annotations

import dataclasses
import functools
import textwrap

import numpy as np

# Terrain ids, one per grid character (floor is 0 so that `terrain == FLOOR` is cheap).
FLOOR, COUNTER, ONION_DISPENSER, TOMATO_DISPENSER, DISH_DISPENSER, POT, SERVING = range(7)
TERRAIN_CHARS = {" ": FLOOR, "X": COUNTER, "O": ONION_DISPENSER, "T": TOMATO_DISPENSER,
                 "D": DISH_DISPENSER, "P": POT, "S": SERVING}
TERRAIN_TO_CHAR = {v: k for k, v in TERRAIN_CHARS.items()}

# Directions in overcooked_ai's order (Direction.ALL_DIRECTIONS): north, south, east, west.
DIRECTIONS = ((0, -1), (0, 1), (1, 0), (-1, 0))
DIRECTION_NAMES = ("north", "south", "east", "west")
UNREACHABLE = 10_000


class LayoutError(ValueError):
    """A layout grid that overcooked_ai would reject."""


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """A parsed kitchen: terrain, start cells and the move/facing tables derived from it."""

    name: str
    grid: tuple[str, ...]        # rows of the original grid, players included
    terrain: np.ndarray          # (height * width,) terrain ids
    start_cells: np.ndarray      # (n_agents,) flat cell of each player's start
    height: int
    width: int

    @property
    def n_cells(self) -> int:
        return self.height * self.width

    @property
    def n_agents(self) -> int:
        return len(self.start_cells)

    def cells_of(self, terrain_id: int) -> np.ndarray:
        return np.flatnonzero(self.terrain == terrain_id)

    def xy(self, cell: int) -> tuple[int, int]:
        return int(cell) % self.width, int(cell) // self.width

    def cell(self, x: int, y: int) -> int:
        return y * self.width + x

    @property
    def neighbor(self) -> np.ndarray:
        """(n_cells, 4): the cell one step in each direction (itself at the border)."""
        out = np.empty((self.n_cells, 4), np.int32)
        for c in range(self.n_cells):
            x, y = self.xy(c)
            for d, (dx, dy) in enumerate(DIRECTIONS):
                nx, ny = x + dx, y + dy
                inside = 0 <= nx < self.width and 0 <= ny < self.height
                out[c, d] = self.cell(nx, ny) if inside else c
        return out

    @property
    def components(self) -> np.ndarray:
        """(n_cells,) connected-component id of each floor cell (-1 elsewhere)."""
        comp = np.full(self.n_cells, -1, np.int32)
        nb, k = self.neighbor, 0
        for start in self.cells_of(FLOOR):
            if comp[start] >= 0:
                continue
            stack = [start]
            comp[start] = k
            while stack:
                c = stack.pop()
                for n in nb[c]:
                    if self.terrain[n] == FLOOR and comp[n] < 0:
                        comp[n] = k
                        stack.append(n)
            k += 1
        return comp

    @property
    def reach(self) -> np.ndarray:
        """(n_components, n_cells): which non-floor tiles agents in each component can face."""
        comp = self.components
        out = np.zeros((comp.max() + 1, self.n_cells), bool)
        nb = self.neighbor
        for c in self.cells_of(FLOOR):
            for n in nb[c]:
                if self.terrain[n] != FLOOR:
                    out[comp[c], n] = True
        return out

    @functools.cached_property
    def walk_distance(self) -> np.ndarray:
        """(n_cells, n_cells): moves between floor cells, ignoring other agents."""
        nb, floor = self.neighbor, self.terrain == FLOOR
        walk = np.full((self.n_cells, self.n_cells), UNREACHABLE, np.int32)
        for start in self.cells_of(FLOOR):
            walk[start, start], frontier = 0, [start]
            while frontier:
                nxt = []
                for c in frontier:
                    for n in nb[c]:
                        if floor[n] and walk[start, n] == UNREACHABLE:
                            walk[start, n] = walk[start, c] + 1
                            nxt.append(n)
                frontier = nxt
        return walk

    @functools.cached_property
    def tile_distance(self) -> np.ndarray:
        """(n_cells, n_cells): moves from a floor cell to a floor cell next to a tile, ignoring
        other agents (UNREACHABLE when there is none or the start is not floor)."""
        nb, floor, walk = self.neighbor, self.terrain == FLOOR, self.walk_distance
        # A tile's distance is the best over the floor cells next to it.
        next_to = np.zeros((self.n_cells, self.n_cells), bool)   # [floor cell, tile]
        for c in self.cells_of(FLOOR):
            next_to[c, nb[c]] = True
        next_to &= ~floor[None, :]
        return np.where(next_to[None, :, :], walk[:, :, None], UNREACHABLE).min(1).astype(np.int32)

    @classmethod
    def from_grid(cls, grid: str | list[str], name: str = "custom") -> "Layout":
        """Parse an overcooked_ai grid (the ``"grid"`` string of a .layout file)."""
        rows = grid.split("\n") if isinstance(grid, str) else list(grid)
        rows = [r.strip() for r in rows if r.strip()]
        if not rows:
            raise LayoutError("empty layout grid")
        width = len(rows[0])
        if any(len(r) != width for r in rows):
            raise LayoutError(f"ragged grid: row lengths {[len(r) for r in rows]}")
        terrain, players = [], {}
        for y, row in enumerate(rows):
            for x, ch in enumerate(row):
                if ch.isdigit() and ch != "0":
                    if ch in players:
                        raise LayoutError(f"player {ch} appears twice")
                    players[ch] = y * width + x
                    ch = " "
                if ch not in TERRAIN_CHARS:
                    raise LayoutError(f"invalid character {ch!r} at (row {y}, col {x}); "
                                      f"valid: {''.join(TERRAIN_CHARS)} and digits 1-9")
                terrain.append(TERRAIN_CHARS[ch])
        terrain = np.array(terrain, np.int32).reshape(len(rows), width)
        border = np.concatenate([terrain[0], terrain[-1], terrain[:, 0], terrain[:, -1]])
        if (border == FLOOR).any():
            raise LayoutError("the grid border must not contain floor cells")
        if sorted(players) != [str(i) for i in range(1, len(players) + 1)] or not players:
            raise LayoutError(f"players must be numbered 1..n, found {sorted(players)}")
        for ch, what in (("D", "a dish dispenser"), ("S", "a serving window"), ("P", "a pot")):
            if not (terrain == TERRAIN_CHARS[ch]).any():
                raise LayoutError(f"the layout needs {what} ({ch!r})")
        if not np.isin(terrain, [ONION_DISPENSER, TOMATO_DISPENSER]).any():
            raise LayoutError("the layout needs an onion or tomato dispenser ('O' or 'T')")
        starts = np.array([players[str(i)] for i in range(1, len(players) + 1)], np.int32)
        return cls(name=name, grid=tuple(rows), terrain=terrain.reshape(-1), start_cells=starts,
                   height=len(rows), width=width)


def _grid(text: str) -> str:
    return textwrap.dedent(text).strip("\n")


# overcooked_ai's data/layouts/cramped_room.layout and forced_coordination.layout.
CRAMPED_ROOM = Layout.from_grid(_grid("""
    XXPXX
    O  2O
    X1  X
    XDXSX
"""), name="cramped_room")

FORCED_COORDINATION = Layout.from_grid(_grid("""
    XXXPX
    O X1P
    O2X X
    D X X
    XXXSX
"""), name="forced_coordination")

LAYOUTS = {layout.name: layout for layout in (CRAMPED_ROOM, FORCED_COORDINATION)}
