"""Sweep Floor (DV-RoCoBench): sweep the yellow and green cubes into the dustpan and dump them
into the trash bin, leaving the other colours on the table.

Alice holds the dustpan (MOVE <cube>, DUMP, WAIT); Bob holds the broom (MOVE <cube>,
SWEEP <cube>, WAIT); both reach every cube. MOVE brings a tool beside a cube (the dustpan on
the near side, the broom on the far side). SWEEP works only when both tools are at that cube and
Alice WAITs: the cube is welded to the broom, carried into the dustpan and handed over to the
dustpan (a weld per dustpan slot). DUMP carries the dustpan over the bin and releases every cube
in it; they fall into the bin. Levels YaGb have a yellow and b green target cubes among 7
(Y1_G1, Y1_G2, Y2_G2) or 9 (Y2_G3, Y3_G3) cubes; a seed shuffles the cubes over a grid of
table spots and jitters them.

Reward (progress increase): +1 when a target cube is swept into the dustpan (the paper's
example) and +1 when it lands in the bin; -1 for each of those events with a distractor cube.
Success: every target cube in the bin and no other cube there. The fewest steps are two per
target (MOVE both tools, SWEEP) plus one DUMP: 5, 7, 9, 11 and 13 on the five levels.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.rocobench import base, physics, scene

AGENTS = ("Alice", "Bob")
LEVELS = {"Y1_G1": (1, 1, 7), "Y1_G2": (1, 2, 7), "Y2_G2": (2, 2, 7), "Y2_G3": (2, 3, 9), "Y3_G3": (3, 3, 9)}
DISTRACTORS = ("pink", "blue", "red")
RGBA = {"yellow": (0.95, 0.85, 0.1, 1), "green": (0.2, 0.75, 0.25, 1), "pink": (0.95, 0.45, 0.7, 1),
        "blue": (0.2, 0.35, 0.9, 1), "red": (0.85, 0.15, 0.15, 1)}
CUBE = 0.02                                   # half size
SPOTS = np.array([(x, y) for x in np.linspace(-0.45, 0.35, 5) for y in np.linspace(-0.18, 0.18, 4)], np.float32)
BIN_XY, BIN_HALF = np.array([0.68, 0.0], np.float32), 0.12
PAN_AT = np.array([0.0, -0.1, 0.004], np.float32)     # dustpan origin relative to the cube it is at
BROOM_AT = np.array([0.0, 0.06, 0.04], np.float32)    # broom origin relative to the cube it is at
SLOTS = np.array([(dx, dy, CUBE + 0.006) for dy in (0.045, 0.0, -0.045) for dx in (-0.045, 0.0, 0.045)],
                 np.float32)                           # cube centres in the dustpan, relative to its origin
AT_TOL = 0.03


def cube_names(level: str) -> tuple[str, ...]:
    y, g, n = LEVELS[level]
    names = [f"yellow_cube_{k}" for k in range(1, y + 1)] + [f"green_cube_{k}" for k in range(1, g + 1)]
    for k in range(n - y - g):
        names.append(f"{DISTRACTORS[k % 3]}_cube_{k // 3 + 1}")
    return tuple(names)


@struct.dataclass
class SweepSym:
    xyz: jax.Array          # (n, 3)
    in_pan: jax.Array       # (n,) welded into the dustpan
    in_bin: jax.Array       # (n,)
    on_table: jax.Array     # (n,)
    alice_at: jax.Array     # (n,) the dustpan is beside this cube
    bob_at: jax.Array       # (n,) the broom is beside this cube


class SweepFloor(base.RocoEnv):
    verbs = {"move": "MOVE <cube>", "sweep": "SWEEP <cube>", "dump": "DUMP", "wait": "WAIT"}

    def __init__(self, level: str, params: base.RocoParams = base.RocoParams()):
        if level not in LEVELS:
            raise KeyError(f"unknown sweep level {level!r}; levels: {', '.join(LEVELS)}")
        self.level = level
        names = cube_names(level)
        n = self.n_cubes = len(names)
        self.target = jnp.asarray([c.startswith(("yellow", "green")) for c in names])
        objects = tuple(scene.Obj(c, (CUBE,) * 3, RGBA[c.split("_")[0]]) for c in names)
        welds = tuple(scene.Weld("Bob", k, tuple(-BROOM_AT)) for k in range(n)) + \
            tuple(scene.Weld("Alice", k, tuple(SLOTS[k])) for k in range(n))
        wall = "0.35 0.35 0.38 1"
        decor = (scene.visual_box("bin_floor", (*BIN_XY, 0.001), (BIN_HALF, BIN_HALF, 0.001), (0.25, 0.25, 0.28, 1))
                 + "".join(scene.visual_box(f"bin_wall{k}", (BIN_XY[0] + dx, BIN_XY[1] + dy, 0.05), (hx, hy, 0.05),
                                            tuple(map(float, wall.split())))
                           for k, (dx, dy, hx, hy) in enumerate([(BIN_HALF, 0, 0.005, BIN_HALF), (-BIN_HALF, 0, 0.005, BIN_HALF),
                                                                 (0, BIN_HALF, BIN_HALF, 0.005), (0, -BIN_HALF, BIN_HALF, 0.005)])))
        pan = ('<geom type="box" pos="0 0 0.002" size="0.075 0.075 0.002" rgba="0.2 0.45 0.8 1" contype="0" conaffinity="0"/>'
               '<geom type="box" pos="0 -0.075 0.02" size="0.075 0.003 0.02" rgba="0.2 0.45 0.8 1" contype="0" conaffinity="0"/>'
               '<geom type="cylinder" pos="0 -0.16 0.06" euler="60 0 0" size="0.008 0.1" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>')
        broom = ('<geom type="box" pos="0 0.01 -0.02" size="0.08 0.012 0.02" rgba="0.6 0.4 0.2 1" contype="0" conaffinity="0"/>'
                 '<geom type="cylinder" pos="0 0.09 0.05" euler="-60 0 0" size="0.008 0.12" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>')
        spec = scene.SceneSpec(f"sweep_{level}", objects, AGENTS, (pan, broom), welds, decor)
        actions = ("WAIT", "DUMP") + tuple(f"MOVE {c}" for c in names) + tuple(f"SWEEP {c}" for c in names)
        super().__init__(f"sweep/{level}", spec, AGENTS, actions, params)
        self._home = jnp.asarray([[0.0, -0.42, 0.15], [0.0, 0.42, 0.15]], jnp.float32)

    # action ids: 0 WAIT, 1 DUMP, 2.. MOVE cube k, 2 + n.. SWEEP cube k
    def _move(self, k):
        return 2 + k

    def _sweep(self, k):
        return 2 + self.n_cubes + k

    def _decode(self, a):
        n = self.n_cubes
        is_move = (a >= 2) & (a < 2 + n)
        is_sweep = a >= 2 + n
        cube = jnp.where(is_sweep, a - 2 - n, jnp.maximum(a - 2, 0))
        return a == 1, is_move, is_sweep, jnp.clip(cube, 0, n - 1)

    # -------------------------------------------------------------- resets
    def _spots(self, key):
        order = jax.random.permutation(key, SPOTS.shape[0])[: self.n_cubes]
        return jnp.asarray(SPOTS)[order]

    def sample_start(self, key):
        k1, k2 = jax.random.split(key)
        xy = self._spots(k1) + jax.random.uniform(k2, (self.n_cubes, 2), minval=-0.02, maxval=0.02)
        xyz = jnp.concatenate([xy, jnp.full((self.n_cubes, 1), CUBE + 0.0005)], -1)
        return xyz, self._home, jnp.zeros(2 * self.n_cubes, bool)

    def sample_unusual(self, key):
        """Target cubes already in the dustpan or in the bin, and the tools beside random cubes."""
        n = self.n_cubes
        ks = jax.random.split(key, 6)
        xyz, _, _ = self.sample_start(ks[0])
        where = jnp.where(self.target, jax.random.randint(ks[1], (n,), 0, 3), 0)   # 0 table, 1 dustpan, 2 bin
        table = where == 0
        # The dustpan beside a cube left on the table (or at its home when none is), the broom likewise.
        pick = lambda k: jnp.argmax(jnp.where(table, jax.random.uniform(k, (n,)), -1.0))
        pan_cube, broom_cube = pick(ks[2]), pick(ks[3])
        same = jax.random.bernoulli(ks[4], 0.5)
        broom_cube = jnp.where(same, pan_cube, broom_cube)
        pan = jnp.where(table.any(), xyz[pan_cube] - jnp.array([0, 0, CUBE + 0.0005]) + PAN_AT, self._home[0])
        broom = jnp.where(table.any(), xyz[broom_cube] - jnp.array([0, 0, CUBE + 0.0005]) + BROOM_AT, self._home[1])
        in_pan = where == 1
        bin_xy = BIN_XY + jax.random.uniform(ks[5], (n, 2), minval=-0.08, maxval=0.08)
        xyz = jnp.where(in_pan[:, None], pan + jnp.asarray(SLOTS[:n]), xyz)
        xyz = jnp.where((where == 2)[:, None], jnp.concatenate([bin_xy, jnp.full((n, 1), CUBE + 0.0005)], -1), xyz)
        eq = jnp.concatenate([jnp.zeros(n, bool), in_pan])
        return xyz, jnp.stack([pan, broom]), eq

    # -------------------------------------------------------------- reading the simulation
    def symbolic(self, state) -> SweepSym:
        n = self.n_cubes
        xyz = self.object_xyz(state)
        in_pan = state.eq[n:]
        carried = state.eq[:n]
        in_bin = (jnp.abs(xyz[:, :2] - BIN_XY).max(-1) < BIN_HALF) & ~in_pan & ~carried
        on_table = ~in_pan & ~in_bin & ~carried
        bottom = xyz - jnp.array([0, 0, CUBE + 0.0005])
        alice_at = on_table & (jnp.abs(state.mocap[0][None, :2] - (bottom[:, :2] + PAN_AT[:2])).max(-1) < AT_TOL)
        bob_at = on_table & (jnp.abs(state.mocap[1][None, :2] - (bottom[:, :2] + BROOM_AT[:2])).max(-1) < AT_TOL)
        return SweepSym(xyz=xyz, in_pan=in_pan, in_bin=in_bin, on_table=on_table, alice_at=alice_at, bob_at=bob_at)

    def check(self, sym: SweepSym, a):
        dump, move, sweep, cube = zip(*(self._decode(a[i]) for i in range(2)))
        codes = []
        for i in range(2):
            c = cube[i]
            v = jnp.where((move[i] | sweep[i]) & ~sym.on_table[c], base.ALREADY_DONE, base.OK)
            if i == 0:
                v = jnp.where(dump[0] & ~sym.in_pan.any(), base.NOTHING_TO_DUMP, v)
                v = jnp.where(sweep[0], base.CANNOT_DO, v)
                v = jnp.where(sweep[1] & (a[0] != base.WAIT), base.MUST_WAIT, v)
            else:
                v = jnp.where(sweep[1] & sym.on_table[c] & ~(sym.alice_at[c] & sym.bob_at[c]),
                              base.TOOLS_NOT_AT_CUBE, v)
                v = jnp.where(dump[1], base.CANNOT_DO, v)
            codes.append(v)
        return jnp.stack(codes).astype(jnp.int32)

    def motion(self, sym: SweepSym, state, a) -> physics.Motion:
        n = self.n_cubes
        dump0, move0, _, c0 = self._decode(a[0])
        _, move1, sweep1, c1 = self._decode(a[1])
        bottom = sym.xyz - jnp.array([0, 0, CUBE + 0.0005])
        here = state.mocap
        # Alice: MOVE -> beside the cube (end of the approach); DUMP -> over the bin (end of the carry).
        pan_to = jnp.where(move0, bottom[c0] + PAN_AT, here[0])
        over_bin = jnp.array([BIN_XY[0], BIN_XY[1], 0.07])
        pan_place = jnp.where(dump0, over_bin, pan_to)
        # Bob: MOVE -> beside the cube; SWEEP -> carry it into its dustpan slot.
        broom_to = jnp.where(move1, bottom[c1] + BROOM_AT, here[1])
        slot = here[0] + jnp.asarray(SLOTS)[c1]
        broom_place = jnp.where(sweep1, slot + BROOM_AT - jnp.array([0, 0, CUBE]), broom_to)
        eye = jnp.eye(n, dtype=bool)
        grasp = jnp.concatenate([eye[c1] & sweep1, jnp.zeros(n, bool)])
        release = jnp.concatenate([eye[c1] & sweep1, state.eq[n:] & dump0])
        attach = jnp.concatenate([jnp.zeros(n, bool), eye[c1] & sweep1])
        return physics.Motion(pick=jnp.stack([pan_to, broom_to]), place=jnp.stack([pan_place, broom_place]),
                              lift=jnp.stack([jnp.where(dump0, 0.1, 0.0), jnp.where(sweep1, 0.015, 0.0)]),
                              grasp=grasp, release=release, attach=attach)

    def arm_rest(self):
        """Where the tools rest with arms (at the start, after a SWEEP and after a DUMP): over each
        robot's edge of the table, in front of its base and clear of the cubes and the bin (the
        arms' home poses would leave the broom beside the bin, where the dustpan dumps)."""
        return np.array([[-0.2, -0.3, 0.15], [0.6, 0.3, 0.15]])

    def arm_carry(self, sym, a):
        """Bob's SWEEP runs along the table; Alice's DUMP lifts the dustpan over the bin and turns it."""
        dump0, _, _, _ = self._decode(a[0])
        _, _, sweep1, _ = self._decode(a[1])
        return jnp.stack([jnp.where(dump0, base.ARM_DUMP, base.ARM_LIFT),
                          jnp.where(sweep1, base.ARM_SWEEP, base.ARM_LIFT)]).astype(jnp.int32)

    def arm_tool_welds(self):
        """The dustpan's slots (Alice's welds); Bob's welds are the broom's grasp of a swept cube."""
        return np.arange(2 * self.n_cubes) >= self.n_cubes

    def progress(self, sym: SweepSym):
        sign = jnp.where(self.target, 1, -1)
        return (sign * ((sym.in_pan | sym.in_bin).astype(jnp.int32) + sym.in_bin)).sum()

    def solved(self, sym: SweepSym):
        return (sym.in_bin == self.target).all()

    def sym_features(self, sym: SweepSym):
        return jnp.concatenate([sym.in_pan, sym.in_bin, sym.on_table, sym.alice_at, sym.bob_at,
                                self.target]).astype(jnp.float32)

    def expert(self, state):
        """Target cubes in index order: MOVE both tools to it, SWEEP it; DUMP once all are swept."""
        sym = self.symbolic(state)
        left = self.target & sym.on_table
        k = jnp.argmax(left)
        ready = sym.alice_at[k] & sym.bob_at[k]
        act = jnp.where(ready, jnp.array([base.WAIT, self._sweep(k)]), jnp.array([self._move(k), self._move(k)]))
        dump = jnp.array([1, base.WAIT])
        act = jnp.where(left.any(), act, jnp.where((sym.in_pan & self.target).any(), dump, jnp.zeros(2, jnp.int32)))
        return act.astype(jnp.int32)

    # -------------------------------------------------------------- text
    def describe(self, state, agent=None) -> str:
        sym = self.symbolic_host(state)
        names = self.object_names
        targets = [c for c, t in zip(names, np.asarray(self.target)) if t]
        lines = [f"Sweep these cubes into the dustpan and dump them into the trash bin: {', '.join(targets)}. "
                 "Leave the other cubes on the table."]
        table = [f"{c} at ({x:.2f}, {y:.2f})" for c, (x, y, _), t in zip(names, sym.xyz, sym.on_table) if t]
        lines.append("Cubes on the table: " + (", ".join(table) if table else "none"))
        pan = [c for c, p in zip(names, sym.in_pan) if p]
        binned = [c for c, b in zip(names, sym.in_bin) if b]
        lines.append("In the dustpan: " + (", ".join(pan) if pan else "nothing"))
        lines.append("In the trash bin: " + (", ".join(binned) if binned else "nothing"))
        at = lambda mask: next((c for c, m in zip(names, mask) if m), None)
        tools = [("Alice", "dustpan", at(sym.alice_at)), ("Bob", "broom", at(sym.bob_at))]
        robot_lines = [f"{who} holds the {tool}, which is " + (f"beside {c}" if c else "not beside any cube on the table")
                       for who, tool, c in tools]
        if agent is not None:
            i = self.agent_index(agent)
            robot_lines[i] = f"You are {AGENTS[i]}. You hold the {tools[i][1]}, which is " + \
                (f"beside {tools[i][2]}" if tools[i][2] else "not beside any cube on the table")
            robot_lines.insert(0, robot_lines.pop(i))
        lines += robot_lines
        lines.append(f"Time step: {int(state.time)} of {self.params.horizon}")
        return "\n".join(lines)

    def extra_targets(self):
        return ("dustpan", "broom", "trash_bin", "table")

    def shape_hint(self, words):
        if words[0] in ("move", "sweep"):
            return f"the target of {words[0].upper()} must be a cube, e.g. '{words[0].upper()} yellow_cube_1'"
        return "e.g. 'MOVE yellow_cube_1', 'SWEEP yellow_cube_1', 'DUMP'"

    def violation_line(self, agent, action, code) -> str:
        who = AGENTS[agent]
        why = {
            base.CANNOT_DO: f"{who} holds the {'dustpan' if agent == 0 else 'broom'} and cannot do that",
            base.ALREADY_DONE: "that cube is no longer on the table",
            base.NOTHING_TO_DUMP: "the dustpan is empty",
            base.MUST_WAIT: "Alice must WAIT while Bob SWEEPs",
            base.TOOLS_NOT_AT_CUBE: "both the dustpan and the broom must be beside the cube first (MOVE both to it)",
        }.get(code, base.VIOLATION_NAMES[code])
        return f"{who}'s action {action} fails: {why}."


def make(level: str, **overrides) -> SweepFloor:
    return SweepFloor(level, base.RocoParams(**overrides))
