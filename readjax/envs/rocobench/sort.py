"""Sort Cubes (DV-RoCoBench): three robots put three cubes on their target panels.

Seven panels lie in a row on the table (panel1 left .. panel7 right). Alice reaches panel1-3
and must put blue_square on panel2; Bob reaches panel3-5 (pink_polygon -> panel4); Chad reaches
panel5-7 (yellow_trapezoid -> panel6). Actions: ``PICK <cube> PLACE <panel>`` (one motion:
grasp, carry, release) and ``WAIT``. A panel that is another cube's target may not be used,
and a panel holds one cube. Cubes move between robots by hand-overs on the shared panels 3 and 5.

Levels (sort1..sort5) are sets of start configurations graded by the fewest joint steps that
solve them, computed by breadth-first search over all legal configurations: sort1 needs 1 step
(at least two cubes misplaced), sort2 and sort3 need 2 (cumulative panel distance 3, resp. 4),
sort4 needs 3 and sort5 needs 4 (14, 4, 6, 16 and 14 configurations). A seed picks one configuration of its level and jitters the
cubes on their panels.

Reward: +1 when a cube lands on its target panel, -1 when one leaves it (progress = cubes on
target). Success: every cube on its target panel.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.rocobench import base, physics, scene

AGENTS = ("Alice", "Bob", "Chad")
CUBES = ("blue_square", "pink_polygon", "yellow_trapezoid")
PANELS = tuple(f"panel{k}" for k in range(1, 8))
TARGET = (1, 3, 5)                       # panel index of each cube's target (panel2, panel4, panel6)
REACH = ((0, 1, 2), (2, 3, 4), (4, 5, 6))
PANEL_X = np.linspace(-0.6, 0.6, 7)
PANEL_Y = 0.0
PANEL_HALF = 0.07
CUBE_HALF = 0.025
HOLD = 0.05                              # gripper above the cube centre while holding
# level -> (fewest joint steps, cumulative panel distance or None, fewest misplaced cubes)
LEVEL_STEPS = {"sort1": (1, None, 2), "sort2": (2, 3, 1), "sort3": (2, 4, 1), "sort4": (3, None, 1),
               "sort5": (4, None, 1)}
COLORS = {"blue_square": (0.15, 0.35, 0.9, 1), "pink_polygon": (0.95, 0.45, 0.7, 1),
          "yellow_trapezoid": (0.95, 0.85, 0.15, 1)}
PANEL_RGBA = ((0.55, 0.55, 0.6, 1), (0.3, 0.45, 0.8, 1), (0.55, 0.55, 0.6, 1), (0.85, 0.5, 0.7, 1),
              (0.55, 0.55, 0.6, 1), (0.85, 0.8, 0.35, 1), (0.55, 0.55, 0.6, 1))


def _actions() -> tuple[str, ...]:
    return ("WAIT",) + tuple(f"PICK {c} PLACE {p}" for c in CUBES for p in PANELS)


def _decode(a):
    """Action id -> (is_pick, cube, panel)."""
    k = jnp.maximum(a - 1, 0)
    return a > 0, k // len(PANELS), k % len(PANELS)


# ---------------------------------------------------------------- the configuration graph
def _legal_config(cfg) -> bool:
    return len(set(cfg)) == len(cfg) and all(not (p in TARGET and TARGET.index(p) != c) for c, p in enumerate(cfg))


def _agent_moves(cfg):
    occupied = set(cfg)
    moves = []
    for r in REACH:
        mv = [None]
        for c in range(len(CUBES)):
            if cfg[c] in r:
                mv += [(c, p) for p in r if p not in occupied and (p not in TARGET or TARGET.index(p) == c)]
        moves.append(mv)
    return moves


@functools.lru_cache(maxsize=1)
def solver():
    """Every legal configuration (cube -> panel), its distance to the goal in joint steps, and one
    optimal joint action (action ids) from it; a table the jitted expert indexes."""
    configs = [c for c in itertools.product(range(len(PANELS)), repeat=len(CUBES)) if _legal_config(c)]
    succ = {}
    for cfg in configs:
        out = []
        for combo in itertools.product(*_agent_moves(cfg)):
            acts = [m for m in combo if m]
            if not acts or len({m[0] for m in acts}) < len(acts) or len({m[1] for m in acts}) < len(acts):
                continue
            new = list(cfg)
            for c, p in acts:
                new[c] = p
            ids = [0 if m is None else 1 + m[0] * len(PANELS) + m[1] for m in combo]
            out.append((ids, tuple(new)))
        succ[cfg] = out
    goal = tuple(TARGET)
    dist = {goal: 0}
    frontier = [goal]
    while frontier:
        nxt = []
        for cfg in configs:
            if cfg in dist:
                continue
            if any(n in dist and dist[n] == dist[frontier[0]] for _, n in succ[cfg]):
                dist[cfg] = dist[frontier[0]] + 1
                nxt.append(cfg)
        frontier = nxt
    table = np.zeros((len(PANELS),) * len(CUBES) + (len(AGENTS),), np.int32)   # default: all WAIT
    for cfg in configs:
        if cfg in dist and dist[cfg] > 0:
            # Among optimal moves, the one with the fewest robots moving.
            best = min((ids for ids, n in succ[cfg] if dist.get(n, 1e9) == dist[cfg] - 1),
                       key=lambda ids: sum(i != 0 for i in ids))
            table[cfg] = best
    return configs, dist, table


def level_configs(level: str) -> np.ndarray:
    steps, cum, misplaced = LEVEL_STEPS[level]
    configs, dist, _ = solver()
    out = [c for c in configs if dist.get(c) == steps
           and (cum is None or sum(abs(p - t) for p, t in zip(c, TARGET)) == cum)
           and sum(p != t for p, t in zip(c, TARGET)) >= misplaced]
    return np.array(out, np.int32)


# ---------------------------------------------------------------- the task
@struct.dataclass
class SortSym:
    panel: jax.Array     # (3,) panel index under each cube, -1 when on none
    held: jax.Array      # (3,) robot holding each cube, -1 when none
    xyz: jax.Array       # (3, 3)


class SortCubes(base.RocoEnv):
    verbs = {"pick": "PICK <cube> PLACE <panel>", "wait": "WAIT"}

    def __init__(self, level: str, params: base.RocoParams = base.RocoParams()):
        if level not in LEVEL_STEPS:
            raise KeyError(f"unknown sort level {level!r}; levels: {', '.join(LEVEL_STEPS)}")
        self.level = level
        self._configs = jnp.asarray(level_configs(level))
        self._table = jnp.asarray(solver()[2])
        objects = tuple(scene.Obj(c, (CUBE_HALF,) * 3, COLORS[c]) for c in CUBES)
        welds = tuple(scene.Weld(a, c, (0.0, 0.0, -HOLD)) for a in AGENTS for c in range(len(CUBES)))
        decor = "".join(scene.visual_box(p, (x, PANEL_Y, 0.001), (PANEL_HALF, PANEL_HALF, 0.001), rgba)
                        for p, x, rgba in zip(PANELS, PANEL_X, PANEL_RGBA))
        gripper = ('<geom type="box" size="0.03 0.012 0.012" rgba="{}" contype="0" conaffinity="0"/>'
                   '<geom type="cylinder" pos="0 0 0.1" size="0.008 0.09" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>')
        tints = ("0.2 0.6 0.9 1", "0.9 0.4 0.3 1", "0.4 0.8 0.4 1")
        spec = scene.SceneSpec(f"sort_{level}", objects, AGENTS, tuple(gripper.format(t) for t in tints), welds, decor)
        super().__init__(f"sort/{level}", spec, AGENTS, _actions(), params)
        self._panel_xyz = jnp.asarray(np.stack([PANEL_X, np.full(7, PANEL_Y), np.zeros(7)], -1), jnp.float32)
        self._home = jnp.asarray([[PANEL_X[1], -0.25, 0.3], [PANEL_X[3], 0.25, 0.3], [PANEL_X[5], -0.25, 0.3]],
                                 jnp.float32)

    def weld(self, robot, cube):
        return robot * len(CUBES) + cube

    # -------------------------------------------------------------- resets
    def _place(self, key, cfg):
        jitter = jax.random.uniform(key, (len(CUBES), 2), minval=-0.015, maxval=0.015)
        xy = self._panel_xyz[cfg, :2] + jitter
        return jnp.concatenate([xy, jnp.full((len(CUBES), 1), CUBE_HALF + 0.0005)], -1)

    def sample_start(self, key):
        k1, k2 = jax.random.split(key)
        cfg = self._configs[jax.random.randint(k1, (), 0, self._configs.shape[0])]
        return self._place(k2, cfg), self._home, jnp.zeros(len(AGENTS) * len(CUBES), bool)

    def sample_unusual(self, key):
        """Any legal configuration, cubes on stop-over panels or already on target included, and
        robots anywhere above the table."""
        configs = jnp.asarray(np.array(solver()[0], np.int32))
        k1, k2, k3 = jax.random.split(key, 3)
        cfg = configs[jax.random.randint(k1, (), 0, configs.shape[0])]
        mocap = self._home + jax.random.uniform(k3, self._home.shape, minval=-0.15, maxval=0.15) * jnp.array([1, 1, 0.3])
        return self._place(k2, cfg), mocap, jnp.zeros(len(AGENTS) * len(CUBES), bool)

    # -------------------------------------------------------------- reading the simulation
    def symbolic(self, state) -> SortSym:
        xyz = self.object_xyz(state)
        d = jnp.abs(xyz[:, None, :2] - self._panel_xyz[None, :, :2]).max(-1)          # (cube, panel)
        on = (d < PANEL_HALF) & (xyz[:, None, 2] < 2 * CUBE_HALF + 0.01)
        panel = jnp.where(on.any(-1), jnp.argmax(on, -1), -1)
        held_m = state.eq.reshape(len(AGENTS), len(CUBES))                               # (robot, cube)
        held = jnp.where(held_m.any(0), jnp.argmax(held_m, 0), -1)
        panel = jnp.where(held >= 0, -1, panel)
        return SortSym(panel=panel.astype(jnp.int32), held=held.astype(jnp.int32), xyz=xyz)

    def check(self, sym: SortSym, a):
        reach = jnp.asarray(np.array([[p in r for p in range(7)] for r in REACH]))       # (robot, panel)
        target_of = jnp.asarray(np.array([TARGET.index(p) if p in TARGET else -1 for p in range(7)]))
        codes = []
        picks = [_decode(a[i]) for i in range(len(AGENTS))]
        for i, (is_pick, c, p) in enumerate(picks):
            cube_panel = sym.panel[c]
            reach_cube = (sym.held[c] == i) | ((cube_panel >= 0) & reach[i, jnp.maximum(cube_panel, 0)])
            other_holder = (sym.held[c] >= 0) & (sym.held[c] != i)
            occupied = (sym.panel == p).any() & (cube_panel != p)
            same = jnp.zeros((), bool)
            for j, (pj, cj, qj) in enumerate(picks):
                if j != i:
                    same = same | (pj & ((cj == c) | (qj == p)))
            v = base.OK
            v = jnp.where(occupied, base.OCCUPIED, v)
            v = jnp.where((target_of[p] >= 0) & (target_of[p] != c), base.TARGET_PANEL, v)
            v = jnp.where(~reach[i, p] | ~reach_cube, base.UNREACHABLE, v)
            v = jnp.where(other_holder, base.UNREACHABLE, v)
            v = jnp.where(same, base.COLLISION, v)
            codes.append(jnp.where(is_pick, v, base.OK))
        return jnp.stack(codes).astype(jnp.int32)

    def motion(self, sym: SortSym, state, a) -> physics.Motion:
        n_eq = len(AGENTS) * len(CUBES)
        pick, place, lift = [], [], []
        grasp = jnp.zeros(n_eq, bool)
        for i in range(len(AGENTS)):
            is_pick, c, p = _decode(a[i])
            here = state.mocap[i]
            held = sym.held[c] == i
            at_cube = jnp.where(held, here, sym.xyz[c] + jnp.array([0, 0, HOLD]))
            on_panel = self._panel_xyz[p] + jnp.array([0, 0, CUBE_HALF + HOLD + 0.006])
            pick.append(jnp.where(is_pick, at_cube, here))
            place.append(jnp.where(is_pick, on_panel, here))
            lift.append(jnp.where(is_pick, 0.15, 0.0))
            grasp = grasp.at[self.weld(i, c)].set(grasp[self.weld(i, c)] | is_pick)
        return physics.Motion(pick=jnp.stack(pick), place=jnp.stack(place), lift=jnp.stack(lift),
                              grasp=grasp, release=grasp, attach=jnp.zeros(n_eq, bool))

    def progress(self, sym: SortSym):
        return (sym.panel == jnp.asarray(TARGET)).sum()

    def solved(self, sym: SortSym):
        return (sym.panel == jnp.asarray(TARGET)).all()

    def configuration(self, state):
        """Which configuration a state is in, as `reset` draws them (the level's set, then jitter):
        each cube's panel (-1 on none) and holder (-1 none); the positions and the robots left out."""
        sym = self.symbolic(state)
        return jnp.concatenate([sym.panel, sym.held]).astype(jnp.int32)

    def sym_features(self, sym: SortSym):
        return jnp.concatenate([jax.nn.one_hot(sym.panel, 7).ravel(), (sym.panel == jnp.asarray(TARGET)).astype(jnp.float32)])

    def expert(self, state):
        """An optimal joint action from the breadth-first-search table (WAIT when a cube is held or
        off the panels, which the table does not cover)."""
        sym = self.symbolic(state)
        ok = (sym.panel >= 0).all()
        act = self._table[tuple(jnp.maximum(sym.panel, 0))]
        return jnp.where(ok, act, 0).astype(jnp.int32)

    # -------------------------------------------------------------- text
    def describe(self, state, agent=None) -> str:
        sym = self.symbolic_host(state)
        where = []
        for c, name in enumerate(CUBES):
            if sym.held[c] >= 0:
                where.append(f"{name} is held by {AGENTS[sym.held[c]]}")
            elif sym.panel[c] >= 0:
                where.append(f"{name} is on {PANELS[sym.panel[c]]}")
            else:
                x, y, _ = sym.xyz[c]
                where.append(f"{name} is on the table at ({x:.2f}, {y:.2f}), on no panel")
        goals = [f"{AGENTS[i]} must put {CUBES[i]} on {PANELS[TARGET[i]]}, can only reach: "
                 + ", ".join(PANELS[p] for p in REACH[i]) for i in range(3)]
        lines = ["Panels panel1 to panel7 lie in a row from left to right."]
        if agent is None:
            lines += goals + where
        else:
            i = self.agent_index(agent)
            held = [CUBES[c] for c in range(3) if sym.held[c] == i]
            lines += [f"You are {AGENTS[i]}. You must put {CUBES[i]} on {PANELS[TARGET[i]]}. You can only reach: "
                      + ", ".join(PANELS[p] for p in REACH[i]) + f"; you hold {held[0] if held else 'nothing'}."]
            for c, name in enumerate(CUBES):
                p = int(sym.panel[c])
                reach = "you can reach it" if (p in REACH[i] or sym.held[c] == i) else "you cannot reach it"
                lines.append(f"{where[c]} ({reach}).")
            lines += [g for k, g in enumerate(goals) if k != i]
        lines.append(f"Time step: {int(state.time)} of {self.params.horizon}")
        return "\n".join(lines)

    def extra_targets(self):
        return PANELS

    def shape_hint(self, words):
        return "e.g. 'PICK blue_square PLACE panel2'"

    def violation_line(self, agent, action, code) -> str:
        who = AGENTS[agent]
        why = {
            base.UNREACHABLE: f"{who} cannot reach that cube or panel (reach: "
                           + ", ".join(PANELS[p] for p in REACH[agent]) + ")",
            base.TARGET_PANEL: "that panel is another cube's target and cannot be used",
            base.OCCUPIED: "that panel already has a cube on it",
            base.COLLISION: "another robot picks the same cube or places on the same panel in this step; the arms would collide",
        }.get(code, base.VIOLATION_NAMES[code])
        return f"{who}'s action {action} fails: {why}."


def make(level: str, **overrides) -> SortCubes:
    return SortCubes(level, base.RocoParams(**overrides))
