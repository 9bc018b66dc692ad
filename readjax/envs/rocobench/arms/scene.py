"""Tabletop scenes with robot arms (opt-in; the tasks' default scenes are unchanged).

`arm_scene(env)` takes a task's scene (`scene.build_xml(env.spec)`, byte for byte what the
task runs today) and adds one arm per agent, RoCo's robots at RoCo's placements:

| family   | agent | arm (gripper)          | RoCo placement     | here (m)             | yaw (deg) |
|----------|-------|------------------------|--------------------|----------------------|-----------|
| sort     | Alice | UR5e (2-finger)        | (-0.7, 1.05, 0.1)  | (-0.7, 0.55, -0.05)  | 90        |
| sort     | Bob   | Panda (2-finger)       | (0, -0.05, 0.1)    | (0, -0.55, -0.05)    | 90        |
| sort     | Chad  | UR5e (suction)         | (0.9, 1.05, 0.1)   | (0.9, 0.55, -0.05)   | 90        |
| sweep    | Alice | UR5e (2-finger)        | (-0.2, -0.2, 0.15) | (-0.2, -0.7, 0.0)    | -90       |
| sweep    | Bob   | Panda (2-finger)       | (0.6, 1.02, 0.1)   | (0.6, 0.52, -0.05)   | -90       |
| sandwich | Chad  | UR5e (suction)         | (-0.1, -0.2, 0.1)  | (-0.1, -0.6, -0.05)* | -90       |
| sandwich | Dave  | Panda (2-finger)       | (0.2, 1.06, 0.17)  | (0.2, 0.56, 0.02)    | -90       |

RoCo's world has its table centred at (0, 0.5) with the top at z = 0.15; ours has the table top as
the plane z = 0 centred at the origin (`ROCO_ORIGIN` maps one to the other), so every placement
keeps its distance to the table and its objects, except Sandwich's Chad (*: 0.1 m closer than
RoCo's, `SHIFTS`, to reach our far row of foods). Dave is RoCo's humanoid arm; a Panda stands in
for it (the issue allows a UR5e or a Panda). Each base faces the table across y (the arms reach
+y from y < 0 and -y from y > 0) and slides along x. The table plane is drawn with RoCo's extent
(3.2 x 0.8 m) so the bases stand beside it; collisions are unchanged (arms never touch the plane).

Sweep's arms hold their tools from the start (`TOOLS`): Alice's gripper the dustpan, Bob's the
broom, welded to their tool bodies as collision geoms (the mocap tools of today's scene stay as
visuals, hidden in images with arms).

The arm bodies come after every object in the tree, so the objects' free joints keep the first
7 * n_objects entries of qpos (the tasks' state) and each arm's slide + hinge joints follow, in
agent order; actuators are one position actuator per joint, in the same order.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import xml.etree.ElementTree as ET

import numpy as np

from readjax.envs.rocobench import scene as base_scene
from readjax.envs.rocobench.arms import models
from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()

ROCO_ORIGIN = (0.0, 0.5, 0.15)         # RoCo's table centre (top surface) in RoCo's world frame
TABLE_HALF = (1.6, 0.4)                # RoCo's table top, half extents (m)

# family -> ((agent, arm kind, gripper, RoCo's base position), ...), agents in the task's order.
PLACEMENTS = {
    "sort": (("Alice", "ur5e", "fingers", (-0.7, 1.05, 0.1)), ("Bob", "panda", "fingers", (0.0, -0.05, 0.1)),
             ("Chad", "ur5e", "suction", (0.9, 1.05, 0.1))),
    "sweep": (("Alice", "ur5e", "fingers", (-0.2, -0.2, 0.15)), ("Bob", "panda", "fingers", (0.6, 1.02, 0.1))),
    "sandwich": (("Chad", "ur5e", "suction", (-0.1, -0.2, 0.1)), ("Dave", "panda", "fingers", (0.2, 1.06, 0.17))),
}
# Not RoCo's: Sandwich's Chad stands 0.1 m closer to the table than RoCo's placement (y = -0.6 here).
# Our layout's far row of foods (y = 0.2, today's spots) lies 0.9 m from RoCo's spot, where the
# UR5e pointing down cannot reach it at the carrying heights; docs/arms.md ("The expert under the
# arms") has the expert measured with and without the shift.
SHIFTS = {("sandwich", "Chad"): (0.0, 0.1, 0.0)}
TINTS = {"Alice": (0.2, 0.6, 0.9, 1), "Bob": (0.9, 0.4, 0.3, 1), "Chad": (0.4, 0.8, 0.4, 1),
         "Dave": (0.3, 0.5, 0.9, 1)}


@dataclasses.dataclass(frozen=True)
class Tool:
    """A tool welded to an arm's gripper from the start (Sweep's dustpan and broom), in the frame of
    the task's end-effector point (the mocap body today's scene moves: the tool's origin, axes
    along the world's). The arm holds it at `grip` with its tool pointing down (the arm's home
    orientation), so the tool's pose is the mocap's whenever the grasp site is at mocap + grip.
    Geoms: (name, "box", half sizes, centre) or (name, "capsule", radius, (from, to)), and whether
    it is the tool's head: a head (pan, broom head) works at table level among the cubes, which
    it pushes in RoCo's physics, so it collides with the arms only; handles collide with the
    arms and the objects, as the arms do."""
    grip: tuple[float, float, float]
    geoms: tuple
    rgba: tuple[float, float, float, float]


# Today's scene draws the dustpan (a 0.15 m square pan with a back wall) and the broom (a 0.16 m
# head) with slanted handles towards their robots; the arms hold them by straight handles rising
# from the back wall and the head (the slanted handles' ends lie too close to the bases).
TOOLS = {
    ("sweep", "Alice"): Tool((0.0, -0.085, 0.165), (
        ("pan_floor", "box", (0.075, 0.075, 0.002), (0.0, 0.0, 0.002), True),
        ("pan_wall", "box", (0.075, 0.003, 0.02), (0.0, -0.075, 0.02), True),
        ("pan_handle", "capsule", (0.008,), ((0.0, -0.085, 0.045), (0.0, -0.085, 0.165)), False)),
        (0.2, 0.45, 0.8, 1)),
    ("sweep", "Bob"): Tool((0.0, 0.01, 0.12), (
        ("broom_head", "box", (0.08, 0.012, 0.02), (0.0, 0.01, -0.02), True),
        ("broom_handle", "capsule", (0.008,), ((0.0, 0.01, 0.01), (0.0, 0.01, 0.12)), False)),
        (0.6, 0.4, 0.2, 1)),
}
HEAD_BITS = 'contype="4" conaffinity="4"'     # arms only (models.ARM_CONTYPE); objects are 2 or 3


def from_roco(p) -> np.ndarray:
    return np.asarray(p, float) - np.asarray(ROCO_ORIGIN)


def facing_yaw(kind: models.ArmKind, pos) -> float:
    """Base yaw that turns the arm's front (its home reach direction) towards the table's long
    axis: +y for a base at y < 0, -y for one at y > 0; wrapped to (-pi, pi]."""
    facing = math.pi / 2 if pos[1] < 0 else -math.pi / 2
    yaw = facing - kind.front_yaw
    return math.atan2(math.sin(yaw), math.cos(yaw))


@dataclasses.dataclass(frozen=True)
class ArmInfo:
    agent: str
    kind: models.ArmKind
    gripper: str
    prefix: str                  # name prefix of its bodies, joints, sites, actuators ("Alice/")
    pos: tuple[float, float, float]     # base position at slide 0 (this scene's frame)
    yaw: float
    joints: tuple[str, ...]      # slide first, then the hinges
    qpos_adr: tuple[int, ...]    # their qpos addresses in the scene
    dof_adr: tuple[int, ...]
    actuators: tuple[int, ...]
    site: str                    # the grasp site (tool centre point; its z axis is the approach direction)
    home: tuple[float, ...]      # slide 0 and the kind's home configuration
    grip: tuple[float, float, float] = (0.0, 0.0, 0.0)   # the grasp site's offset from the task's end-effector point (`Tool.grip`)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def standalone_xml(self) -> str:
        """This arm alone at its placement (same kinematics, a small model for IK)."""
        return models.standalone_xml(self.kind, self.pos, self.yaw, self.gripper, prefix=self.prefix)


@dataclasses.dataclass(frozen=True)
class ArmScene:
    name: str
    family: str
    xml: str
    model: mujoco.MjModel
    arms: tuple[ArmInfo, ...]
    home_qpos: np.ndarray        # qpos0 of the objects with every arm at home
    home_ctrl: np.ndarray

    def arm(self, agent: str) -> ArmInfo:
        for a in self.arms:
            if a.agent == agent:
                return a
        raise KeyError(f"no arm for {agent!r}; arms: {', '.join(a.agent for a in self.arms)}")


def family_of(spec_name: str) -> str:
    fam = spec_name.split("_", 1)[0]
    if fam not in PLACEMENTS:
        raise KeyError(f"no arm placements for scene {spec_name!r}; families: {', '.join(PLACEMENTS)}")
    return fam


def arm_specs(family: str):
    """(agent, kind, gripper, position here, yaw) per arm of a family."""
    out = []
    for agent, kind_name, gripper, roco_pos in PLACEMENTS[family]:
        kind = models.KINDS[kind_name]
        pos = from_roco(roco_pos) + np.asarray(SHIFTS.get((family, agent), (0.0, 0.0, 0.0)))
        out.append((agent, kind, gripper, pos, facing_yaw(kind, pos)))
    return out


def home_site(kind: models.ArmKind, pos, yaw: float, gripper: str):
    """(position, rotation matrix) of an arm's grasp site at its home configuration (slide 0)."""
    m = mujoco.MjModel.from_xml_string(models.standalone_xml(kind, pos, yaw, gripper))
    d = mujoco.MjData(m)
    d.qpos[:] = (0.0,) + tuple(kind.home)
    mujoco.mj_kinematics(m, d)
    site = m.site("arm/grasp_site").id
    return d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()


def tool_xml(prefix: str, tool: Tool, kind: models.ArmKind, R: np.ndarray) -> list[ET.Element]:
    """The tool's geoms in the arm's tool body (the grasp site sits at (0, 0, tool_length) there,
    unrotated), placed so that they keep the task frame's pose when the site has rotation R."""
    site = np.array([0.0, 0.0, kind.tool_length])
    to_body = lambda p: site + R.T @ (np.asarray(p, float) - np.asarray(tool.grip, float))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.T.reshape(-1))
    rgba = " ".join(f"{x:g}" for x in tool.rgba)
    out = []
    for name, kind_, size, where, head in tool.geoms:
        bits = HEAD_BITS if head else f'contype="{models.ARM_CONTYPE}" conaffinity="{models.ARM_CONAFFINITY}"'
        floats = base_scene.format_floats
        shape = (f'fromto="{floats(np.concatenate([to_body(where[0]), to_body(where[1])]))}"'
                 if kind_ == "capsule" else f'pos="{floats(to_body(where))}" quat="{floats(quat)}"')
        out.append(ET.fromstring(f'<geom name="{prefix}{name}" type="{kind_}" size="{floats(size)}" '
                                 f'{shape} rgba="{rgba}" mass="0.1" {bits}/>'))
    return out


def build_arm_xml(spec: base_scene.SceneSpec, family: str | None = None, pedestal: bool = True) -> str:
    """The task's scene MJCF with its family's arms (and their tools, `TOOLS`) added (see the module
    docstring)."""
    family = family or family_of(spec.name)
    root = ET.fromstring(base_scene.build_xml(spec))
    world = root.find("worldbody")
    table = world.find("geom[@name='table']")
    table.set("size", f"{TABLE_HALF[0]} {TABLE_HALF[1]} 0.05")
    actuators, excludes = [], []
    for agent, kind, gripper, pos, yaw in arm_specs(family):
        prefix = f"{agent}/"
        body, _, exclude = models.arm_xml(prefix, kind, pos, yaw, gripper=gripper, rgba=TINTS.get(agent, (0.6, 0.6, 0.7, 1)),
                                          pedestal=0.75 + pos[2] if pedestal else 0.0)
        node = ET.fromstring(body)
        tool = TOOLS.get((family, agent))
        if tool is not None:
            node.find(f".//body[@name='{prefix}tool']").extend(tool_xml(prefix, tool, kind, home_site(kind, pos, yaw, gripper)[1]))
        world.append(node)
        actuators.append(models.actuators_xml(prefix, kind))
        excludes += exclude
    act = ET.fromstring(f"<actuator>{''.join(actuators)}</actuator>")
    contact = ET.fromstring("<contact>" + "".join(f'<exclude body1="{a}" body2="{b}"/>' for a, b in excludes) + "</contact>")
    root.append(contact)
    root.append(act)
    return ET.tostring(root, encoding="unicode")


@functools.lru_cache(maxsize=None)
def _scene_from_spec(spec: base_scene.SceneSpec, family: str | None = None) -> ArmScene:
    family = family or family_of(spec.name)
    xml = build_arm_xml(spec, family)
    model = mujoco.MjModel.from_xml_string(xml)
    arms = []
    qpos = model.qpos0.copy()
    ctrl = np.zeros(model.nu)
    for agent, kind, gripper, pos, yaw in arm_specs(family):
        prefix = f"{agent}/"
        names = [f"{prefix}slide"] + [f"{prefix}joint{i + 1}" for i in range(len(kind.dh))]
        jids = [model.joint(n).id for n in names]
        home = (0.0,) + tuple(kind.home)
        qadr = tuple(int(model.jnt_qposadr[j]) for j in jids)
        acts = tuple(model.actuator(n).id for n in names)
        qpos[list(qadr)] = home
        ctrl[list(acts)] = home
        grip = TOOLS[(family, agent)].grip if (family, agent) in TOOLS else (0.0, 0.0, 0.0)
        arms.append(ArmInfo(agent, kind, gripper, prefix, tuple(float(x) for x in pos), yaw, tuple(names), qadr,
                            tuple(int(model.jnt_dofadr[j]) for j in jids), acts, f"{prefix}grasp_site", home, grip))
    return ArmScene(spec.name, family, xml, model, tuple(arms), qpos, ctrl)


def arm_scene(task) -> ArmScene:
    """An `ArmScene` for a task made by `readjax.envs.make`."""
    return _scene_from_spec(task.spec)
