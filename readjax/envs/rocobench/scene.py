"""MJCF scenes of the tabletop tasks, generated from a small spec (one per task level).

Every scene has the same skeleton: the table top is the ground plane (z = 0); each robot is a
mocap end-effector body (its gripper or tool drawn as visual-only geoms, no collision); every
object is a free box; static decor (panels, bin, cutting board) is visual-only. A weld equality
constraint joins a robot (or a tool body) to an object; all start inactive and the task switches
them with ``eq_active`` to grasp, carry and release. Objects collide with the table, and with
each other only where a task stacks them (sandwich).

Where objects collide with each other, MJX would collide every pair of them every substep (4
contact slots, 16 constraint rows a pair, live or not). A task that knows at most N pairs touch at
once sets `SceneSpec.touching_pairs` = N: the task's model (`build_model`) then carries MJX's
``max_geom_pairs`` = N, and MJX collides only the N pairs whose bounding spheres are nearest each
substep. C MuJoCo ignores the setting (it collides every pair and finds the same live contacts),
so the host and MJX simulate the same scene. The arms' scene (`arms/scene.py`, from `build_xml`)
does not take it: its arm geoms' pairs must all be checked.

The tasks' models solve with `SOLVER_ITERATIONS` = 2 Newton iterations (the MJCF, and the arms'
scene with it, keeps 4): MJX under vmap runs every iteration for every env, where C MuJoCo stops
once converged. This moves objects: the expert's final object positions differ from 4 iterations'
by at most 0.7 mm in C MuJoCo (Make Sandwich; Sweep and Sort 0.03 mm), and every level is still
solved in its fewest steps (docs/measurements/2026-12-22-sandwich-physics.md).
"""

from __future__ import annotations

import dataclasses

from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()

TIMESTEP = 0.01     # s; one high-level action is `physics.SUBSTEPS` of these
SOLVER_ITERATIONS = 2   # Newton iterations of the tasks' models (`build_model`; the MJCF says 4)


@dataclasses.dataclass(frozen=True)
class Obj:
    name: str
    half: tuple[float, float, float]          # box half sizes (m)
    rgba: tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Weld:
    body: str                                 # a robot's mocap body (or a tool body)
    obj: int                                  # index into SceneSpec.objects
    offset: tuple[float, float, float]        # object position relative to the body while welded


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    name: str
    objects: tuple[Obj, ...]
    robots: tuple[str, ...]                   # mocap bodies, one per agent, in agent order
    robot_geoms: tuple[str, ...]              # MJCF geoms drawn on each robot body (visual)
    welds: tuple[Weld, ...]
    decor: str = ""                           # static visual MJCF inside <worldbody>
    stack_objects: bool = False               # objects collide with each other
    touching_pairs: int = 0                   # at most this many object pairs touch at once (0: no cap)


def format_floats(v) -> str:
    """Numbers as an MJCF attribute value (space-separated, 4 significant digits)."""
    return " ".join(f"{x:.4g}" for x in v)


def build_xml(spec: SceneSpec) -> str:
    # Collision bits: the table is (1, 2); objects are (2, 1) (table only) or (3, 3) (also each other).
    obj_bits = 'contype="3" conaffinity="3"' if spec.stack_objects else 'contype="2" conaffinity="1"'
    bodies = []
    for i, o in enumerate(spec.objects):
        z = o.half[2] + 0.001
        bodies.append(
            f'<body name="{o.name}" pos="{0.3 + 0.06 * i:.3f} 0.8 {z:.4f}"><freejoint/>'
            f'<geom type="box" size="{format_floats(o.half)}" rgba="{format_floats(o.rgba)}" {obj_bits} density="400" '
            f'friction="1 0.01 0.001"/></body>')
    robots = []
    for name, geoms in zip(spec.robots, spec.robot_geoms):
        robots.append(f'<body name="{name}" mocap="true" pos="0 0 0.3">{geoms}</body>')
    welds = [f'<weld name="weld{k}" body1="{w.body}" body2="{spec.objects[w.obj].name}" '
             f'relpose="{format_floats(w.offset)} 1 0 0 0" active="false" solref="0.02 1"/>'
             for k, w in enumerate(spec.welds)]
    return f"""<mujoco model="{spec.name}">
  <option timestep="{TIMESTEP}" iterations="4" ls_iterations="8"><flag eulerdamp="disable"/></option>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="1024"/></visual>
  <default><geom solref="0.01 1" solimp="0.95 0.99 0.001"/></default>
  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.72 0.6 0.45" rgb2="0.68 0.56 0.42" width="64" height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0 0 2.5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="1 -1 2" dir="-0.4 0.4 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="overview" pos="0 -1.05 1.0" xyaxes="1 0 0 0 0.72 0.69"/>
    <geom name="table" type="plane" size="1.2 1.0 0.05" material="table" contype="1" conaffinity="2"/>
    {spec.decor}
    {"".join(bodies)}
    {"".join(robots)}
  </worldbody>
  <equality>{"".join(welds)}</equality>
</mujoco>"""


def build_model(spec: SceneSpec) -> mujoco.MjModel:
    """The task's model: `build_xml`'s scene solved with `SOLVER_ITERATIONS`, with MJX's cap on
    object pairs where the spec sets one."""
    xml = build_xml(spec)
    if spec.touching_pairs:
        cap = f'<custom><numeric name="max_geom_pairs" data="{spec.touching_pairs}"/></custom>'
        xml = xml.replace("</mujoco>", f"  {cap}\n</mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.iterations = SOLVER_ITERATIONS
    return model


def visual_box(name: str, pos, half, rgba) -> str:
    """A static, visual-only box (panels, bin walls, cutting board)."""
    return (f'<geom name="{name}" type="box" pos="{format_floats(pos)}" size="{format_floats(half)}" '
            f'rgba="{format_floats(rgba)}" contype="0" conaffinity="0"/>')

