"""Kinematic models of the UR5e and the Franka Panda, written as MJCF from their published
Denavit-Hartenberg parameters (no meshes, nothing downloaded).

Every body of the chain sits at a DH frame, so the joint of body i turns about its local z axis and
the MuJoCo forward kinematics is the DH product by construction (tests/test_arms.py checks it
against an independent DH evaluation):

- UR5e, standard (distal) DH, Universal Robots' published values:
  T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i); body i+1 sits at (a_i, 0, d_i), rotated Rx(alpha_i).
- Panda, modified (proximal, Craig) DH, Franka's published values:
  T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i); body i sits at (a, -d sin alpha, d cos alpha),
  rotated Rx(alpha), in body i-1.

Collision geometry is capsules along each link's DH offsets (one or two per link, radii set per
link below) plus a gripper stand-in of boxes: capsule-capsule, capsule-box, box-box and every
primitive-plane pair have MJX collision functions (cylinder-box has none, so no collision cylinder
is used anywhere). Masses are approximate published link masses; the bodies carry gravity
compensation so the position actuators hold a pose the way a real arm's controller does.

An arm is mounted on a base body that slides along world x (range +-1.3 m, part of IK) and is
turned by a fixed yaw so that its workspace faces the table (see `scene.py`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

TAU = 2.0 * math.pi


@dataclasses.dataclass(frozen=True)
class ArmKind:
    name: str
    convention: str                        # "standard" or "modified" DH
    dh: tuple[tuple[float, float, float], ...]   # (a, d, alpha) per joint; modified: (a_{i-1}, d_i, alpha_{i-1})
    limits: tuple[tuple[float, float], ...]      # joint ranges (rad)
    flange: tuple[float, float, float]     # flange origin in the last body (m)
    flange_yaw: float                      # rotation of the tool about the flange normal (rad)
    tool_length: float                     # flange -> tool centre point (the grasp site) along the normal
    radii: tuple[float, ...]               # capsule radius per link (link 0 = the fixed base)
    masses: tuple[float, ...]              # kg per link (link 0 = base), approximate
    kp: tuple[float, ...]                  # position-actuator gains per joint (N m / rad)
    home: tuple[float, ...]                # a configuration with the tool pointing down in front
    front_yaw: float                       # direction (in the base frame) the arm reaches at home
    gripper: str                           # "fingers" (two boxes) or "suction"
    trim: tuple[float, ...] = ()           # per link: shorten its last capsule at the far end (m)


# Universal Robots UR5e: d1=0.1625, a2=-0.425, a3=-0.3922, d4=0.1333, d5=0.0997, d6=0.0996 (m);
# alpha = (pi/2, 0, 0, pi/2, -pi/2, 0). Limits +-2 pi, elbow +-pi (the elbow's self-collision range).
UR5E = ArmKind(
    name="ur5e", convention="standard",
    dh=((0.0, 0.1625, math.pi / 2), (-0.425, 0.0, 0.0), (-0.3922, 0.0, 0.0),
        (0.0, 0.1333, math.pi / 2), (0.0, 0.0997, -math.pi / 2), (0.0, 0.0996, 0.0)),
    limits=((-TAU, TAU), (-TAU, TAU), (-math.pi, math.pi), (-TAU, TAU), (-TAU, TAU), (-TAU, TAU)),
    flange=(0.0, 0.0, 0.0), flange_yaw=0.0, tool_length=0.15,
    radii=(0.075, 0.06, 0.055, 0.045, 0.04, 0.04, 0.035),
    masses=(4.0, 3.761, 8.058, 2.846, 1.37, 1.3, 0.365),
    kp=(2000.0, 2000.0, 1500.0, 500.0, 500.0, 500.0),
    # At q=0 the UR5e is stretched along -x of its base frame; this home bends the elbow up and
    # points the tool straight down 0.5 m in front of the base (along -x), about 0.3 m above it.
    home=(0.0, -1.9, 1.9, -1.5708, -1.5708, 0.0),
    front_yaw=math.pi, gripper="fingers",
)

# Franka Emika Panda (modified DH, Franka's documentation): a = (0, 0, 0, 0.0825, -0.0825, 0, 0.088),
# d = (0.333, 0, 0.316, 0, 0.384, 0, 0), alpha = (0, -pi/2, pi/2, pi/2, -pi/2, pi/2, pi/2);
# flange d = 0.107; the hand is turned -pi/4 about the flange normal, its TCP 0.1034 m further.
PANDA = ArmKind(
    name="panda", convention="modified",
    dh=((0.0, 0.333, 0.0), (0.0, 0.0, -math.pi / 2), (0.0, 0.316, math.pi / 2), (0.0825, 0.0, math.pi / 2),
        (-0.0825, 0.384, -math.pi / 2), (0.0, 0.0, math.pi / 2), (0.088, 0.0, math.pi / 2)),
    limits=((-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
            (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)),
    flange=(0.0, 0.0, 0.107), flange_yaw=-math.pi / 4, tool_length=0.1034,
    radii=(0.07, 0.065, 0.065, 0.06, 0.06, 0.055, 0.05, 0.045),
    masses=(3.0, 4.97, 0.646, 3.23, 3.59, 1.23, 1.67, 0.735),
    kp=(2000.0, 2000.0, 1500.0, 1500.0, 500.0, 500.0, 300.0),
    home=(0.0, -0.3, 0.0, -2.4, 0.0, 2.1, 0.7854),
    front_yaw=0.0, gripper="fingers",
    # The forearm capsule stops short of the wrist, which the link-5 sphere covers (as the real
    # forearm narrows there): otherwise link 7, 0.088 m off the forearm axis, would always touch it.
    trim=(0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0),
)

KINDS = {"ur5e": UR5E, "panda": PANDA}
SLIDE_RANGE = 1.3          # m either side of the placement
SLIDE_KP = 5000.0


# ---------------------------------------------------------------- small rotation helpers
def quat_x(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def quat_z(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _f(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in v)


def child_offsets(kind: ArmKind):
    """(pos, quat) of body i+1 in body i for i = 0..n-1 (body 0: the arm's base frame), and the
    capsule segments of link i in body i (a list of (from, to) points)."""
    n = len(kind.dh)
    offsets, segments = [], []
    if kind.convention == "standard":
        # Body 1 is at the base frame; body i+1 at (a_i, 0, d_i) rotated Rx(alpha_i) in body i.
        offsets.append((np.zeros(3), np.array([1.0, 0, 0, 0])))
        segments.append([])
        for a, d, alpha in kind.dh:
            offsets.append((np.array([a, 0.0, d]), quat_x(alpha)))
            seg = []
            if abs(d) > 0.01:
                seg.append((np.zeros(3), np.array([0.0, 0.0, d])))
            if abs(a) > 0.01:
                seg.append((np.array([0.0, 0.0, d]), np.array([a, 0.0, d])))
            segments.append(seg)
        offsets = offsets[:n + 1]
    else:
        # Body i at (a_{i-1}, -d_i sin alpha_{i-1}, d_i cos alpha_{i-1}) rotated Rx(alpha_{i-1}) in body i-1.
        for a, d, alpha in kind.dh:
            offsets.append((np.array([a, -d * math.sin(alpha), d * math.cos(alpha)]), quat_x(alpha)))
        for i in range(n):
            if i + 1 < n:
                a, d, alpha = kind.dh[i + 1]
                corner = np.array([a, 0.0, 0.0])
                end = np.array([a, -d * math.sin(alpha), d * math.cos(alpha)])
            else:
                corner, end = np.zeros(3), np.asarray(kind.flange, float)
            seg = []
            if np.linalg.norm(corner) > 0.01:
                seg.append((np.zeros(3), corner))
            if np.linalg.norm(end - corner) > 0.01:
                seg.append((corner, end))
            segments.append(seg)
        # link 0 (the base) reaches up to body 1
        segments.insert(0, [(np.zeros(3), offsets[0][0] * 0.55)])
        segments[1] = [(-offsets[0][0] * 0.45, np.zeros(3))] + segments[1]
    if kind.convention == "standard":
        segments[0] = [(np.zeros(3), np.array([0.0, 0.0, 0.09]))]
    return offsets, segments


# Collision bits: arms are contype 4, conaffinity 6: they touch each other (4 & 4) and the objects
# (objects are contype 2 or 3), never the table plane (contype 1, conaffinity 2), which is infinite
# for collisions while the bases stand beside the table, below its top.
ARM_CONTYPE, ARM_CONAFFINITY = 4, 6


def _geom(name, kind_, size, rgba, *, fromto=None, pos=None, quat=None, mass=None, collide=True):
    attrs = [f'name="{name}"', f'type="{kind_}"', f'size="{_f(size)}"', f'rgba="{_f(rgba)}"']
    if fromto is not None:
        attrs.append(f'fromto="{_f(fromto)}"')
    if pos is not None:
        attrs.append(f'pos="{_f(pos)}"')
    if quat is not None:
        attrs.append(f'quat="{_f(quat)}"')
    if mass is not None:
        attrs.append(f'mass="{mass:.6g}"')
    if collide:
        attrs.append(f'contype="{ARM_CONTYPE}" conaffinity="{ARM_CONAFFINITY}"')
    else:
        attrs.append('contype="0" conaffinity="0" mass="0"' if mass is None else 'contype="0" conaffinity="0"')
    return f"<geom {' '.join(attrs)}/>"


def _gripper(prefix: str, kind: ArmKind, gripper: str, rgba) -> str:
    """Geoms of the tool (in the tool frame: z along the flange normal, origin at the flange) and
    the grasp site at the tool centre point."""
    L = kind.tool_length
    dark = (0.2, 0.2, 0.22, 1)
    if gripper == "suction":
        # A suction cup: a capsule body (collides) with a visual cylinder cup at its end.
        geoms = (_geom(f"{prefix}suction", "capsule", (0.02,), dark, fromto=(0, 0, 0.01, 0, 0, L - 0.03), mass=0.3)
                 + _geom(f"{prefix}suction_cup", "cylinder", (0.025, 0.01), (0.15, 0.15, 0.15, 1),
                         pos=(0, 0, L - 0.01), collide=False))
    else:
        # A parallel gripper: a palm box and two finger boxes (open), fingers along the tool's y axis.
        palm_h = 0.35 * L
        geoms = (_geom(f"{prefix}palm", "box", (0.03, 0.045, palm_h / 2), dark, pos=(0, 0, palm_h / 2), mass=0.6)
                 + "".join(_geom(f"{prefix}finger{k}", "box", (0.01, 0.006, (L - palm_h) / 2), rgba,
                                 pos=(0, s * 0.035, palm_h + (L - palm_h) / 2), mass=0.05)
                           for k, s in ((1, 1.0), (2, -1.0))))
    site = f'<site name="{prefix}grasp_site" pos="0 0 {L:.6g}" size="0.01" rgba="1 0.2 0.2 1" group="4"/>'
    return geoms + site


def arm_xml(prefix: str, kind: ArmKind, pos, yaw: float, *, gripper: str | None = None,
            rgba=(0.55, 0.6, 0.7, 1), pedestal: float = 0.0) -> tuple[str, list[str], list[tuple[str, str]]]:
    """MJCF of one arm (a <body> for <worldbody>), its joint names (slide first) and the body pairs
    to exclude from collisions (links within two joints of each other).

    `pos` is the base's world position at slide 0, `yaw` the base frame's rotation about z; the
    slide joint moves the whole arm along world x. `pedestal` > 0 adds a visual column of that
    height under the base."""
    gripper = gripper or kind.gripper
    offsets, segments = child_offsets(kind)
    n = len(kind.dh)
    joints = [f"{prefix}slide"] + [f"{prefix}joint{i + 1}" for i in range(n)]
    bodies = [f"{prefix}base"] + [f"{prefix}link{i + 1}" for i in range(n)]
    col = lambda i: rgba if i % 2 else (0.85, 0.85, 0.88, 1)

    def link_geoms(i):
        if not segments[i]:      # a link with no DH length (a wrist housing): one sphere
            return _geom(f"{prefix}link{i}_s", "sphere", (kind.radii[i],), col(i), pos=(0, 0, 0), mass=kind.masses[i])
        out = []
        segs = list(segments[i])
        if i < len(kind.trim) and kind.trim[i] > 0:
            a, b = segs[-1]
            segs[-1] = (a, b - (b - a) * kind.trim[i] / np.linalg.norm(b - a))
        for k, (a, b) in enumerate(segs):
            m = kind.masses[i] / len(segs)
            out.append(_geom(f"{prefix}link{i}_c{k}", "capsule", (kind.radii[i],), col(i),
                             fromto=np.concatenate([a, b]), mass=m))
        return "".join(out)

    ped = ""
    if pedestal > 0:
        ped = (f'<geom name="{prefix}pedestal" type="box" pos="0 0 {-pedestal / 2:.6g}" '
               f'size="0.09 0.09 {pedestal / 2:.6g}" rgba="0.3 0.3 0.32 1" contype="0" conaffinity="0" mass="0"/>')
    # Innermost first: the tool sits on the last link at the flange, turned by flange_yaw.
    tool_pos = np.asarray(kind.flange, float)
    if kind.convention == "standard":          # the last DH offset leads to the flange (alpha_n = 0)
        assert abs(kind.dh[-1][2]) < 1e-12
        tool_pos = tool_pos + offsets[n][0]
    tool = (f'<body name="{prefix}tool" pos="{_f(tool_pos)}" quat="{_f(quat_z(kind.flange_yaw))}" gravcomp="1">'
            f'<site name="{prefix}flange_site" size="0.005" group="4"/>'
            f'{_gripper(prefix, kind, gripper, rgba)}</body>')
    inner = tool
    for i in range(n, 0, -1):
        lo, hi = kind.limits[i - 1]
        p, q = offsets[i - 1]
        inner = (f'<body name="{bodies[i]}" pos="{_f(p)}" quat="{_f(q)}" gravcomp="1">'
                 f'<joint name="{joints[i]}" type="hinge" axis="0 0 1" range="{math.degrees(lo):.10g} {math.degrees(hi):.10g}" '
                 f'damping="5" armature="0.5"/>'
                 f'{link_geoms(i)}{inner}</body>')
    xml = (f'<body name="{prefix}mount" pos="{_f(pos)}" gravcomp="1">'
           f'<joint name="{joints[0]}" type="slide" axis="1 0 0" range="{-SLIDE_RANGE} {SLIDE_RANGE}" damping="200" armature="1"/>'
           f'{ped}'
           f'<body name="{bodies[0]}" quat="{_f(quat_z(yaw))}" gravcomp="1">{link_geoms(0)}{inner}</body></body>')
    chain = bodies + [f"{prefix}tool"]
    exclude = [(chain[i], chain[j]) for i in range(len(chain)) for j in range(i + 2, min(i + 3, len(chain)))]
    return xml, joints, exclude


def actuators_xml(prefix: str, kind: ArmKind) -> str:
    n = len(kind.dh)
    out = [f'<position name="{prefix}slide" joint="{prefix}slide" kp="{SLIDE_KP:g}" dampratio="1" '
           f'ctrlrange="{-SLIDE_RANGE} {SLIDE_RANGE}"/>']
    for i in range(n):
        lo, hi = kind.limits[i]
        out.append(f'<position name="{prefix}joint{i + 1}" joint="{prefix}joint{i + 1}" kp="{kind.kp[i]:g}" '
                   f'dampratio="1" ctrlrange="{lo:.10g} {hi:.10g}"/>')
    return "".join(out)


def standalone_xml(kind: ArmKind, pos=(0.0, 0.0, 0.0), yaw: float = 0.0, gripper: str | None = None,
                   prefix: str = "arm/") -> str:
    """One arm alone (no table, no objects): the same kinematics as in a scene at that placement,
    and the cheap model the IK solvers run on."""
    body, _, exclude = arm_xml(prefix, kind, pos, yaw, gripper=gripper)
    ex = "".join(f'<exclude body1="{a}" body2="{b}"/>' for a, b in exclude)
    return (f'<mujoco model="{kind.name}"><option timestep="0.01"/>'
            f'<worldbody>{body}</worldbody><contact>{ex}</contact>'
            f'<actuator>{actuators_xml(prefix, kind)}</actuator></mujoco>')


# ---------------------------------------------------------------- DH forward kinematics (reference)
def dh_fk(kind: ArmKind, q) -> np.ndarray:
    """4x4 pose of the flange in the arm's base frame, from the DH parameters alone."""
    def rz(t):
        c, s = math.cos(t), math.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def rx(t):
        c, s = math.cos(t), math.sin(t)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def tr(x, y, z):
        m = np.eye(4)
        m[:3, 3] = (x, y, z)
        return m

    T = np.eye(4)
    for (a, d, alpha), qi in zip(kind.dh, q):
        if kind.convention == "standard":
            T = T @ rz(qi) @ tr(0, 0, d) @ tr(a, 0, 0) @ rx(alpha)
        else:
            T = T @ rx(alpha) @ tr(a, 0, 0) @ rz(qi) @ tr(0, 0, d)
    return T @ tr(*kind.flange)
