"""Make Sandwich (DV-RoCoBench): two robots stack the recipe's food on the cutting board.

Chad stands on the right and reaches only the right half of the table, Dave the left half; both
reach the cutting board in the middle. Actions: ``PICK <food>``, ``PUT <food> on <target>``
(target: another food, ``cutting_board`` or ``table``; ``table`` is the first free spot on the
robot's own side) and ``WAIT``; a robot holds one food, and at most one robot may PUT per step.
recipe1..recipe3 share one layout of eight foods (recipes of 3, 5 and 7 layers); recipe4 is the
paper's big sandwich (9 layers, ten foods). A seed alternates the recipe's foods between the two
sides (so both robots must work: the fewest steps is layers + 1, e.g. 8 for recipe3), starting
from a random side, and shuffles every food over its side's spots.

Reward (progress increase): +1 for each layer that extends the correct prefix of the stack on
the board, -1 when a layer of it is lost. Success: the board's stack, bottom to top, is the
recipe. Copies of one food (the two bread slices, the two beef patties) are interchangeable.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.rocobench import base, physics, scene

AGENTS = ("Chad", "Dave")
SIDE_SIGN = (1.0, -1.0)                   # Chad: right (x > 0), Dave: left
LAYOUT_A = ("bread_slice1", "bread_slice2", "bacon", "cheese", "tomato", "cucumber", "ham", "lettuce")
LAYOUT_B = ("bread_slice1", "bread_slice2", "tomato", "cheese", "beef_patty1", "beef_patty2", "ham",
            "cucumber", "bacon", "onion")
RECIPES = {
    "recipe1": (LAYOUT_A, ("bread_slice1", "cheese", "bread_slice2")),
    "recipe2": (LAYOUT_A, ("bread_slice1", "ham", "cheese", "tomato", "bread_slice2")),
    "recipe3": (LAYOUT_A, ("bread_slice1", "bacon", "cheese", "tomato", "cucumber", "ham", "bread_slice2")),
    "recipe4": (LAYOUT_B, ("bread_slice1", "tomato", "cheese", "beef_patty1", "ham", "cucumber", "bacon",
                           "beef_patty2", "bread_slice2")),
}
RGBA = {"bread_slice": (0.9, 0.75, 0.45, 1), "bacon": (0.75, 0.25, 0.2, 1), "cheese": (1.0, 0.85, 0.2, 1),
        "tomato": (0.9, 0.15, 0.1, 1), "cucumber": (0.3, 0.7, 0.3, 1), "ham": (0.95, 0.6, 0.6, 1),
        "lettuce": (0.5, 0.85, 0.35, 1), "beef_patty": (0.45, 0.25, 0.15, 1), "onion": (0.85, 0.8, 0.9, 1)}
HALF = (0.04, 0.04, 0.01)                 # every food is a 8 x 8 x 2 cm slab
BOARD_HALF = 0.1
REACH_X = 0.12                            # each robot reaches |x| up to the far edge of the board
SPOTS = np.array([(x, y) for x in (0.28, 0.4, 0.52) for y in (-0.2, -0.07, 0.07, 0.2)], np.float32)  # one side, x > 0
HOLD = 0.04
XY_TOL = 0.05


def kind(name: str) -> str:
    """Copies of a food share a kind: bread_slice1 and bread_slice2 are both bread_slice."""
    return re.sub(r"\d+$", "", name)


@struct.dataclass
class SandwichSym:
    xyz: jax.Array        # (n, 3)
    held_by: jax.Array    # (n,) robot holding it, -1 when none
    on_board: jax.Array   # (n,) resting in the board's footprint
    covered: jax.Array    # (n,) another food lies on it
    level: jax.Array      # (n,) height in the board stack (0 = bottom), -1 when not on the board
    prefix: jax.Array     # () layers of the recipe correctly stacked from the bottom


class MakeSandwich(base.RocoEnv):
    verbs = {"pick": "PICK <food>", "put": "PUT <food> on <food|cutting_board|table>", "wait": "WAIT"}

    def __init__(self, level: str, params: base.RocoParams = base.RocoParams()):
        if level not in RECIPES:
            raise KeyError(f"unknown sandwich level {level!r}; levels: {', '.join(RECIPES)}")
        self.level = level
        foods, self.recipe = RECIPES[level]
        n = self.n_foods = len(foods)
        kinds = sorted({kind(f) for f in foods})
        self._kind = jnp.asarray([kinds.index(kind(f)) for f in foods])
        self._recipe_kind = jnp.asarray([kinds.index(kind(f)) for f in self.recipe])
        self._recipe_idx = np.array([foods.index(f) for f in self.recipe])
        objects = tuple(scene.Obj(f, HALF, RGBA[kind(f)]) for f in foods)
        welds = tuple(scene.Weld(a, k, (0.0, 0.0, -HOLD)) for a in AGENTS for k in range(n))
        decor = scene.visual_box("cutting_board", (0, 0, 0.001), (BOARD_HALF, BOARD_HALF, 0.001), (0.55, 0.35, 0.2, 1))
        hand = ('<geom type="box" size="0.03 0.012 0.012" rgba="{}" contype="0" conaffinity="0"/>'
                '<geom type="cylinder" pos="0 0 0.1" size="0.008 0.09" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>')
        # Foods lie flat on spots far apart or on one another (a PUT lands on a top food's middle):
        # touching pairs form stacks, at most n - 1 of them; n leaves one spare for a food landing.
        spec = scene.SceneSpec(f"sandwich_{level}", objects, AGENTS,
                               (hand.format("0.9 0.4 0.3 1"), hand.format("0.3 0.5 0.9 1")), welds, decor,
                               stack_objects=True, touching_pairs=n)
        # ids: 0 WAIT, 1..n PICK f, then PUT f on (each other food, cutting_board, table), f-major.
        self._targets = foods + ("cutting_board", "table")
        actions = ["WAIT"] + [f"PICK {f}" for f in foods]
        put = []
        for i, f in enumerate(foods):
            for j, g in enumerate(self._targets):
                if j != i:
                    actions.append(f"PUT {f} on {g}")
                    put.append((i, j))
        self._put = jnp.asarray(np.array(put, np.int32))
        super().__init__(f"sandwich/{level}", spec, AGENTS, tuple(actions), params)
        self._home = jnp.asarray([[0.3, -0.35, 0.25], [-0.3, 0.35, 0.25]], jnp.float32)
        self._sign = jnp.asarray(SIDE_SIGN)

    def _decode(self, a):
        """Action id -> (is_pick, is_put, food, target) with target n = board, n + 1 = table."""
        n = self.n_foods
        is_pick = (a >= 1) & (a <= n)
        is_put = a > n
        k = jnp.clip(a - n - 1, 0, self._put.shape[0] - 1)
        food = jnp.where(is_pick, a - 1, self._put[k, 0])
        target = jnp.where(is_put, self._put[k, 1], -1)
        return is_pick, is_put, jnp.clip(food, 0, n - 1), target

    def pick_id(self, food):
        return 1 + food

    def put_id(self, food, target):
        # PUT rows are food-major over n + 1 targets (all but the food itself).
        n1 = self.n_foods + 1
        return 1 + self.n_foods + food * n1 + jnp.where(target > food, target - 1, target)

    # -------------------------------------------------------------- resets
    def _layout(self, key):
        """Recipe foods alternate sides from a random first side; the others pick sides at random."""
        n = self.n_foods
        k1, k2, k3 = jax.random.split(key, 3)
        first = jax.random.bernoulli(k1).astype(jnp.int32)
        side = jax.random.randint(k2, (n,), 0, 2)
        order = jnp.asarray(self._recipe_idx)
        side = side.at[order].set((first + jnp.arange(len(order))) % 2)
        # Shuffle each side's spots (Gumbel ranks) and give foods distinct spots on their side.
        rank = jnp.argsort(jnp.argsort(jax.random.uniform(k3, (n,)) + 2.0 * side))
        spot = jnp.where(side == 0, rank, rank - (side == 0).sum())
        xy = jnp.asarray(SPOTS)[spot % SPOTS.shape[0]] * jnp.stack([self._sign[side], jnp.ones(n)], -1)
        return side, xy

    def sample_start(self, key):
        _, xy = self._layout(key)
        xyz = jnp.concatenate([xy, jnp.full((self.n_foods, 1), HALF[2] + 0.0005)], -1)
        return xyz, self._home, jnp.zeros(2 * self.n_foods, bool)

    def sample_unusual(self, key):
        """A correctly half-built stack on the board (0 .. layers - 1 layers), and each robot
        holding a food of its side with probability 1/2, hovering anywhere over its side."""
        n, L = self.n_foods, len(self.recipe)
        k1, k2, k3, k4 = jax.random.split(key, 4)
        side, xy = self._layout(k1)
        built = jax.random.randint(k2, (), 0, L)
        xyz = jnp.concatenate([xy, jnp.full((n, 1), HALF[2] + 0.0005)], -1)
        for p, f in enumerate(self._recipe_idx):
            on = p < built
            xyz = xyz.at[f].set(jnp.where(on, jnp.array([0.0, 0.0, HALF[2] * (2 * p + 1) + 0.0005]), xyz[f]))
        stacked = jnp.zeros(n, bool).at[jnp.asarray(self._recipe_idx)].set(jnp.arange(L) < built)
        mocap, eq = self._home, jnp.zeros((2, n), bool)
        for r in range(2):
            kr = jax.random.fold_in(k3, r)
            mine = (side == r) & ~stacked
            f = jnp.argmax(jnp.where(mine, jax.random.uniform(kr, (n,)), -1.0))
            hold = jax.random.bernoulli(jax.random.fold_in(k4, r)) & mine.any()
            hover = jnp.array([SIDE_SIGN[r] * 0.35, 0.0, 0.2]) + jax.random.uniform(kr, (3,), minval=-0.1, maxval=0.1) * jnp.array([1, 2, 0.5])
            mocap = mocap.at[r].set(jnp.where(hold, hover, mocap[r]))
            xyz = xyz.at[f].set(jnp.where(hold, hover - jnp.array([0, 0, HOLD]), xyz[f]))
            eq = eq.at[r, f].set(hold)
        return xyz, mocap, eq.reshape(-1)

    # -------------------------------------------------------------- reading the simulation
    def symbolic(self, state) -> SandwichSym:
        n = self.n_foods
        xyz = self.object_xyz(state)
        held_m = state.eq.reshape(2, n)
        held_by = jnp.where(held_m.any(0), jnp.argmax(held_m, 0), -1)
        free = held_by < 0
        on_board = free & (jnp.abs(xyz[:, :2]).max(-1) < BOARD_HALF) & (xyz[:, 2] < 0.3)
        near = (jnp.abs(xyz[:, None, :2] - xyz[None, :, :2]).max(-1) < XY_TOL) & free[:, None] & free[None, :]
        above = xyz[None, :, 2] > xyz[:, None, 2] + HALF[2]            # [i, j]: j above i
        covered = (near & above).any(-1)
        below = (on_board[None, :] & (xyz[None, :, 2] < xyz[:, None, 2])).sum(-1)
        level = jnp.where(on_board, below, -1)
        L = len(self.recipe)
        at_level = (level[None, :] == jnp.arange(L)[:, None])                    # (L, n)
        match = (at_level & (self._kind[None, :] == self._recipe_kind[:, None])).any(-1)
        prefix = jnp.cumprod(match.astype(jnp.int32)).sum()
        return SandwichSym(xyz=xyz, held_by=held_by.astype(jnp.int32), on_board=on_board, covered=covered,
                           level=level.astype(jnp.int32), prefix=prefix)

    def _reaches(self, r, x):
        return x * SIDE_SIGN[r] > -REACH_X

    def check(self, sym: SandwichSym, a):
        n = self.n_foods
        dec = [self._decode(a[r]) for r in range(2)]
        n_puts = sum(d[1].astype(jnp.int32) for d in dec)
        board_empty = ~sym.on_board.any()
        codes = []
        for r, (is_pick, is_put, f, t) in enumerate(dec):
            holding = (sym.held_by == r).any()
            # PICK
            vp = jnp.where(~self._reaches(r, sym.xyz[f, 0]), base.UNREACHABLE, base.OK)
            vp = jnp.where(sym.covered[f], base.OCCUPIED, vp)
            vp = jnp.where((sym.held_by[f] >= 0) & (sym.held_by[f] != r), base.UNREACHABLE, vp)
            vp = jnp.where(holding, base.HANDS_FULL, vp)
            other = dec[1 - r]
            vp = jnp.where(other[0] & (other[2] == f), base.COLLISION, vp)
            # PUT
            tg = jnp.clip(t, 0, n - 1)
            on_food = t < n
            vt = jnp.where(on_food & (sym.covered[tg] | (sym.held_by[tg] >= 0)), base.OCCUPIED, base.OK)
            vt = jnp.where(on_food & ~self._reaches(r, sym.xyz[tg, 0]), base.UNREACHABLE, vt)
            vt = jnp.where((t == n) & ~board_empty, base.OCCUPIED, vt)
            vt = jnp.where(on_food & other[0] & (other[2] == tg), base.COLLISION, vt)
            vt = jnp.where(n_puts > 1, base.TWO_PUTS, vt)
            vt = jnp.where(sym.held_by[f] != r, base.NOT_HOLDING, vt)
            codes.append(jnp.where(is_pick, vp, jnp.where(is_put, vt, base.OK)))
        return jnp.stack(codes).astype(jnp.int32)

    def arm_rest(self):
        """The end-effectors' home points over each robot's own side: the arms' homes (0.5 m in
        front of each base) lie over the other robot's side (Chad's base is at x = -0.1, Dave's at
        x = 0.2), where resting there collides with the other arm at work."""
        return np.asarray(self._home, float)

    def arm_put_on(self, sym, a):
        """The food a PUT puts the held food on (its arm may touch it), -1 for the board or table."""
        out = []
        for r in range(2):
            _, is_put, _, t = self._decode(a[r])
            out.append(jnp.where(is_put & (t >= 0) & (t < self.n_foods), t, -1))
        return jnp.stack(out).astype(jnp.int32)

    def _table_spot(self, sym, r):
        """The first spot of robot r's side with no food on or near it."""
        spots = jnp.asarray(SPOTS) * jnp.array([SIDE_SIGN[r], 1.0])
        busy = (jnp.abs(spots[:, None, :] - sym.xyz[None, :, :2]).max(-1) < 2 * HALF[0] + 0.01).any(-1)
        return spots[jnp.argmin(busy)]

    def motion(self, sym: SandwichSym, state, a) -> physics.Motion:
        n = self.n_foods
        pick, place, lift = [], [], []
        grasp, release = jnp.zeros((2, n), bool), jnp.zeros((2, n), bool)
        for r in range(2):
            is_pick, is_put, f, t = self._decode(a[r])
            here = state.mocap[r]
            # PICK: down to the food, grasp, straight up to carrying height.
            at_food = sym.xyz[f] + jnp.array([0, 0, HOLD])
            up = jnp.concatenate([sym.xyz[f, :2], jnp.array([0.22])])
            # PUT: carry over the target, lower onto it and let go just above.
            tg = jnp.clip(t, 0, n - 1)
            drop = HALF[2] + 0.004 + HOLD
            onto = jnp.where(t < n, sym.xyz[tg] + jnp.array([0, 0, 2 * HALF[2]]),
                             jnp.where(t == n, jnp.array([0.0, 0.0, HALF[2]]),
                                       jnp.concatenate([self._table_spot(sym, r), jnp.array([HALF[2]])])))
            onto = onto + jnp.array([0, 0, drop - HALF[2]])
            pick.append(jnp.where(is_pick, at_food, here))
            place.append(jnp.where(is_pick, up, jnp.where(is_put, onto, here)))
            lift.append(jnp.where(is_put, 0.08, 0.0))
            grasp = grasp.at[r, f].set(is_pick)
            release = release.at[r, f].set(is_put)
        return physics.Motion(pick=jnp.stack(pick), place=jnp.stack(place), lift=jnp.stack(lift),
                              grasp=grasp.reshape(-1), release=release.reshape(-1), attach=jnp.zeros(2 * n, bool))

    def progress(self, sym: SandwichSym):
        return sym.prefix

    def solved(self, sym: SandwichSym):
        return (sym.prefix == len(self.recipe)) & (sym.on_board.sum() == len(self.recipe))

    def configuration(self, state):
        """Which spot layout a state is in, as `reset` draws them (no jitter): each food's table spot
        (0 .. 23: SPOTS on Chad's side, then mirrored on Dave's; -1 off the spots), its holder (-1
        none) and its level on the board (-1 off it); the robots left out."""
        sym = self.symbolic(state)
        spots = jnp.concatenate([jnp.asarray(SPOTS) * jnp.array([s, 1.0]) for s in SIDE_SIGN])      # (24, 2)
        at = (jnp.abs(sym.xyz[:, None, :2] - spots[None]).max(-1) < XY_TOL) & (sym.held_by < 0)[:, None]
        at &= (sym.xyz[:, 2] < 2 * HALF[2])[:, None]                      # lying on the table itself
        spot = jnp.where(at.any(-1), jnp.argmax(at, -1), -1)
        return jnp.concatenate([spot, sym.held_by, sym.level]).astype(jnp.int32)

    def sym_features(self, sym: SandwichSym):
        L = len(self.recipe)
        return jnp.concatenate([jax.nn.one_hot(sym.held_by, 2).ravel(), sym.on_board, sym.covered,
                                jax.nn.one_hot(sym.level, L).ravel(), (sym.prefix / L)[None]]).astype(jnp.float32)

    def expert(self, state):
        """The robot holding the next layer PUTs it on the stack; a free robot PICKs the next layer
        (or the one after, while the other robot brings the next); a useless food goes back to the
        table; wrong layers on the board are taken off first, top down."""
        sym = self.symbolic(state)
        n, L = self.n_foods, len(self.recipe)
        p = jnp.minimum(sym.prefix, L - 1)
        kinds = self._recipe_kind
        usable = ~sym.on_board & ~sym.covered
        need_kind = kinds[p]
        next_kind = kinds[jnp.minimum(p + 1, L - 1)]
        has_next = p + 1 < L
        wrong = sym.on_board.sum() > sym.prefix              # layers above the correct prefix
        top = jnp.argmax(jnp.where(sym.on_board, sym.level, -1))
        put_target = jnp.where(sym.on_board.any(), top, n)
        need_held = ((self._kind == need_kind) & (sym.held_by >= 0)).any()
        acts = []
        for r in range(2):
            held = sym.held_by == r
            h = jnp.argmax(held)
            holding = held.any()
            reach = self._reaches(r, sym.xyz[:, 0]) & (sym.held_by < 0) & usable
            cand_need = reach & (self._kind == need_kind)
            cand_next = reach & (self._kind == next_kind) & has_next
            other_reach_need = (self._reaches(1 - r, sym.xyz[:, 0]) & usable & (sym.held_by < 0)
                                & (self._kind == need_kind)).any()
            a_put = self.put_id(h, put_target)
            a_table = self.put_id(h, n + 1)
            a_pick_need = self.pick_id(jnp.argmax(cand_need))
            a_pick_next = self.pick_id(jnp.argmax(cand_next))
            free_act = jnp.where(~need_held & cand_need.any(), a_pick_need,
                                 jnp.where(cand_next.any() & (need_held | other_reach_need), a_pick_next, base.WAIT))
            useful = (self._kind[h] == need_kind) | (has_next & (self._kind[h] == next_kind))
            held_act = jnp.where(self._kind[h] == need_kind, a_put,
                                 jnp.where(has_next & (self._kind[h] == next_kind), base.WAIT, a_table))
            # A wrong stack: the first free robot lifts its top layer; robots keep useful food meanwhile.
            first_free = (r == 0) | (sym.held_by == 0).any()
            fix_act = jnp.where(holding, jnp.where(useful, base.WAIT, a_table),
                                jnp.where(first_free, self.pick_id(top), base.WAIT))
            acts.append(jnp.where(wrong, fix_act, jnp.where(holding, held_act, free_act)))
        # One PUT per step: Chad's goes first.
        dave_put = acts[1] > n
        acts[1] = jnp.where((acts[0] > n) & dave_put, base.WAIT, acts[1])
        done = self.solved(sym)
        return jnp.where(done, 0, jnp.stack(acts)).astype(jnp.int32)

    # -------------------------------------------------------------- text
    def describe(self, state, agent=None) -> str:
        sym = self.symbolic_host(state)
        names = self.object_names
        lines = [f"Recipe (bottom to top): {', '.join(self.recipe)}. Copies of a food (bread slices, beef patties) "
                 "are interchangeable."]
        stack = sorted((int(l), names[i]) for i, l in enumerate(sym.level) if l >= 0)
        lines.append("On the cutting_board (bottom to top): " + (", ".join(f for _, f in stack) if stack else "nothing"))
        sides = {0: [], 1: []}
        for i, f in enumerate(names):
            if sym.held_by[i] >= 0 or sym.on_board[i]:
                continue
            x = float(sym.xyz[i, 0])
            under = [names[j] for j in range(len(names)) if j != i and sym.held_by[j] < 0
                     and abs(sym.xyz[j, 0] - x) < XY_TOL and abs(sym.xyz[j, 1] - sym.xyz[i, 1]) < XY_TOL
                     and sym.xyz[j, 2] < sym.xyz[i, 2] - HALF[2]]
            where = f"{f} (on {under[0]})" if under else f
            sides[0 if x > 0 else 1].append(where)
        lines.append("Food on the right side (Chad's): " + (", ".join(sides[0]) or "none"))
        lines.append("Food on the left side (Dave's): " + (", ".join(sides[1]) or "none"))
        robot = []
        for r in range(2):
            held = [names[i] for i in range(len(names)) if sym.held_by[i] == r]
            side = "right" if r == 0 else "left"
            robot.append(f"{AGENTS[r]} reaches the {side} side and the cutting_board, and holds "
                         f"{held[0] if held else 'nothing'}")
        if agent is not None:
            i = self.agent_index(agent)
            robot[i] = "You are " + robot[i].replace(" reaches", ": you reach", 1).replace(", and holds", "; you hold", 1)
            robot.insert(0, robot.pop(i))
        lines += robot
        lines.append(f"Time step: {int(state.time)} of {self.params.horizon}")
        return "\n".join(lines)

    def extra_targets(self):
        return ("cutting_board", "table")

    def shape_hint(self, words):
        if words[0] == "put":
            return "a food cannot be put on itself; e.g. 'PUT ham on cutting_board', 'PUT cheese on ham', 'PUT ham on table'"
        return "e.g. 'PICK ham'"

    def violation_line(self, agent, action, code) -> str:
        who = AGENTS[agent]
        side = "right" if agent == 0 else "left"
        why = {
            base.UNREACHABLE: f"{who} can only reach food on the {side} side and on the cutting_board",
            base.OCCUPIED: "something is on top of it (or the cutting_board already has food: put it on the top food)",
            base.HANDS_FULL: f"{who} already holds a food; PUT it first",
            base.NOT_HOLDING: f"{who} does not hold that food; PICK it first",
            base.TWO_PUTS: "only one robot may PUT in a step",
            base.COLLISION: "the other robot works on the same food in this step; the arms would collide",
        }.get(code, base.VIOLATION_NAMES[code])
        return f"{who}'s action {action} fails: {why}."


def make(level: str, **overrides) -> MakeSandwich:
    return MakeSandwich(level, base.RocoParams(**overrides))
