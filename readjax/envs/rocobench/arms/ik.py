"""Inverse kinematics of an arm's grasp site: damped least squares, batched in JAX on MJX, and the
same algorithm on the host in C MuJoCo (numpy).

One solve takes a start configuration q0 (the arm's slide + hinge joints), a target position and a
target orientation (a quaternion, w first) and runs K restarts in parallel: restart 0 starts at
q0 (clipped into the joint limits), the others at q0 perturbed uniformly by +-`perturb` rad on
every hinge and +-`perturb_slide` m on the slide (RoCo perturbs by +-0.5 rad). Each restart runs
`iters` fixed iterations (`lax.scan`) of

    e  = [p* - p ;  w * log(R* R^T)]                   (6,) position and weighted rotation error
    J  = [Jp ; w * Jr]                                  (6, n) the site's Jacobian over the arm's joints
    dq = J^T (J J^T + lambda^2 I)^-1 e,  scaled down to norm <= max_step
    q  = clip(q + dq, lower, upper)                     joint limits every iteration

with p, R, Jp, Jr from `mjx.kinematics`, `mjx.com_pos` and `mjx.jac` at the site's point (host:
`mj_kinematics`, `mj_comPos`, `mj_jacSite`). A restart succeeds when the position error is below
`pos_tol` (1 cm), the orientation error below `rot_tol` (0.1 rad) and q is within limits. The
answer is the successful restart closest to q0 (joint-space distance; the smoothest motion),
or, when none succeeds, the one with the smallest weighted error.

`reach_ok` is the cheap test RoCo makes before IK ("Out of reach"): the target must lie within the
arm's reach radius of its shoulder for some slide position, and between the table top and the
arm's highest reach.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.rocobench.arms import models
from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()
from mujoco import mjx  # noqa: E402


@dataclasses.dataclass(frozen=True)
class IKConfig:
    iters: int = 50
    restarts: int = 12
    damping: float = 0.05        # lambda
    rot_weight: float = 0.3      # metres per radian in the error and the Jacobian
    max_step: float = 0.4        # largest joint update per iteration (norm)
    perturb: float = 0.5         # restart perturbation of the hinges (rad)
    perturb_slide: float = 0.2   # and of the slide (m)
    global_restarts: int = 7     # of the restarts, this many start anywhere within the limits
    pos_tol: float = 0.01
    rot_tol: float = 0.1


def compiler_options() -> dict | None:
    """XLA options for jitting MJX kinematics of deep chains. On CPU, XLA's fusion emitters
    recompute shared intermediates of a deep body tree (an arm is 9-11 bodies deep) at a cost that
    grows exponentially with the depth: one `mjx.kinematics` of a Panda took ~13 ms with them and
    ~0.08 ms without (this machine, jax 0.10.2). Turned off per jitted function, on CPU only."""
    return {"xla_cpu_use_fusion_emitters": False} if jax.default_backend() == "cpu" else None


def jit(fn, **kw):
    """`jax.jit` with `compiler_options()`; use it for anything that runs MJX kinematics of an arm."""
    return jax.jit(fn, compiler_options=compiler_options(), **kw)


@struct.dataclass
class IKResult:
    q: jax.Array            # (..., n) best configuration of the arm's joints
    success: jax.Array      # (...,) bool
    pos_err: jax.Array      # (...,) m
    rot_err: jax.Array      # (...,) rad
    restart: jax.Array      # (...,) which restart it came from


# ---------------------------------------------------------------- rotation math, numpy or jax
def mat_to_quat(R, xp=jnp):
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (branch-free, any of numpy / jax;
    one float64 matrix on the host takes `_mat_to_quat_host`, the same numbers)."""
    if xp is np and isinstance(R, np.ndarray) and R.shape == (3, 3) and R.dtype == np.float64:
        return _mat_to_quat_host(R)
    return mat_to_quat_branch_free(R, xp)


def mat_to_quat_branch_free(R, xp=jnp):
    """`mat_to_quat` as jitted code computes it: every candidate, then the chosen one."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    cands = []
    s = xp.sqrt(xp.maximum(1.0 + t, 1e-12)) * 2
    cands.append(xp.stack([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]))
    s = xp.sqrt(xp.maximum(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-12)) * 2
    cands.append(xp.stack([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]))
    s = xp.sqrt(xp.maximum(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 1e-12)) * 2
    cands.append(xp.stack([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s]))
    s = xp.sqrt(xp.maximum(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 1e-12)) * 2
    cands.append(xp.stack([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4]))
    k = xp.argmax(xp.stack([t, R[0, 0], R[1, 1], R[2, 2]]))
    q = xp.stack(cands)[k]
    q = q * xp.where(q[0] < 0, -1.0, 1.0)
    return q / xp.linalg.norm(q)


def _mat_to_quat_host(R: np.ndarray) -> np.ndarray:
    """`mat_to_quat`'s numbers for one float64 matrix, bit for bit (the same operations in the same
    order, only the chosen candidate computed): the host IK calls it ~50,000 times a training, where
    the branch-free numpy version's small-array calls were a quarter of an arm step's time."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    t = a + e + i
    diag = [t, a, e, i]
    k = diag.index(max(diag))           # np.argmax: the first of the largest
    if k == 0:
        s = math.sqrt(max(1.0 + t, 1e-12)) * 2
        q = [s / 4, (h - f) / s, (c - g) / s, (d - b) / s]
    elif k == 1:
        s = math.sqrt(max(1.0 + a - e - i, 1e-12)) * 2
        q = [(h - f) / s, s / 4, (b + d) / s, (c + g) / s]
    elif k == 2:
        s = math.sqrt(max(1.0 + e - a - i, 1e-12)) * 2
        q = [(c - g) / s, (b + d) / s, s / 4, (f + h) / s]
    else:
        s = math.sqrt(max(1.0 + i - a - e, 1e-12)) * 2
        q = [(d - b) / s, (c + g) / s, (f + h) / s, s / 4]
    q = np.array(q) * (-1.0 if q[0] < 0 else 1.0)
    return q / np.linalg.norm(q)


def quat_to_mat(q, xp=jnp):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return xp.stack([
        xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)]),
        xp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)]),
        xp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])])


def rot_error(R_target, R, xp=jnp):
    """Rotation vector (world frame) that turns R into R_target: log(R_target R^T); |.| is the angle."""
    q = mat_to_quat(R_target @ R.T, xp)
    v = q[1:]
    n = xp.linalg.norm(v)
    angle = 2 * xp.arctan2(n, q[0])
    return v * xp.where(n > 1e-9, angle / xp.maximum(n, 1e-9), 2.0 / xp.maximum(q[0], 1e-9))


def down_quat(yaw: float = 0.0, xp=np):
    """Tool pointing straight down (site z axis = world -z), its x axis at `yaw` in the table plane."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    R = xp.stack([xp.stack([c, s, 0.0 * c]), xp.stack([s, -c, 0.0 * c]), xp.stack([0.0 * c, 0.0 * c, -1.0 + 0.0 * c])])
    return mat_to_quat(R, xp)


def dls_step(J, e, cfg: IKConfig, xp):
    w = xp.asarray([1.0, 1.0, 1.0, cfg.rot_weight, cfg.rot_weight, cfg.rot_weight])
    Jw, ew = J * w[:, None], e * w
    A = Jw @ Jw.T + (cfg.damping ** 2) * xp.eye(6)
    dq = Jw.T @ xp.linalg.solve(A, ew)
    norm = xp.linalg.norm(dq)
    return dq * xp.minimum(1.0, cfg.max_step / xp.maximum(norm, 1e-12))


def select_restart(q, q0, pos_err, rot_err, ok, cfg: IKConfig, xp):
    dist = xp.linalg.norm(q - q0[None], axis=-1)
    score = xp.where(ok, dist, 1e6 + pos_err + cfg.rot_weight * rot_err)
    return xp.argmin(score)


def start_configs(solver, u, q0, target_pos, xp):
    """The K restarts from K-1 uniform draws u in [-1, 1]^n: q0 itself; q0 perturbed by
    +-perturb rad on the hinges and +-perturb_slide m on the slide (RoCo's restarts); and the last
    `global_restarts` anywhere in the limits (hinges within +-pi) with the slide put under the
    target's x, where the arm reaches best."""
    cfg = solver.cfg
    n_global = min(cfg.global_restarts, cfg.restarts - 1)
    n_local = cfg.restarts - 1 - n_global
    scale = xp.concatenate([xp.asarray([cfg.perturb_slide]), xp.full(solver.n - 1, cfg.perturb)])
    local = q0[None] + u[:n_local] * scale
    lo = xp.maximum(solver.lo, -math.pi)
    hi = xp.minimum(solver.hi, math.pi)
    glob = lo + (u[n_local:] + 1.0) * 0.5 * (hi - lo)
    slide = xp.clip(target_pos[0] - solver.slide_x0, solver.lo[0], solver.hi[0])
    glob = xp.concatenate([xp.full((n_global, 1), 1.0) * slide, glob[:, 1:]], axis=1)
    return xp.concatenate([q0[None], local, glob])


def _slide_x0(model: mujoco.MjModel, joint: str) -> float:
    """World x of the slide joint's body at qpos0 (the slide moves it along x)."""
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    return float(d.xpos[model.jnt_bodyid[model.joint(joint).id]][0])


def _joint_info(model: mujoco.MjModel, joints):
    jids = [model.joint(j).id for j in joints]
    qadr = np.array([model.jnt_qposadr[j] for j in jids])
    dadr = np.array([model.jnt_dofadr[j] for j in jids])
    lo = np.array([model.jnt_range[j][0] for j in jids])
    hi = np.array([model.jnt_range[j][1] for j in jids])
    return qadr, dadr, lo, hi


# ---------------------------------------------------------------- MJX (jit, vmap)
class MjxIK:
    """IK of one arm on MJX. `model` is the arm's standalone model (`ArmInfo.standalone_xml`) or a
    whole scene; `joints` the arm's joint names (slide first), `site` its grasp site."""

    def __init__(self, model: mujoco.MjModel, joints, site: str, config: IKConfig = IKConfig()):
        self.cfg = config
        self.mj_model = model
        self.qadr, self.dadr, lo, hi = _joint_info(model, joints)
        self.lo, self.hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
        self.site = model.site(site).id
        self.body = int(model.site_bodyid[self.site])
        self.model = mjx.put_model(model)
        self.data = mjx.make_data(self.model)
        self.qpos0 = jnp.asarray(model.qpos0, jnp.float32)
        self.n = len(joints)
        self.slide_x0 = _slide_x0(model, joints[0])

    def fk(self, q, qpos=None):
        """Site position (3,), rotation (3, 3) and Jacobian (6, n) at the arm configuration q."""
        qpos = (self.qpos0 if qpos is None else qpos).at[self.qadr].set(q)
        d = self.data.replace(qpos=qpos)
        d = mjx.kinematics(self.model, d)
        d = mjx.com_pos(self.model, d)
        p, R = d.site_xpos[self.site], d.site_xmat[self.site].reshape(3, 3)
        jp, jr = mjx.jac(self.model, d, p, self.body)
        return p, R, jnp.concatenate([jp[self.dadr].T, jr[self.dadr].T])

    def errors(self, q, target_pos, target_R, qpos=None):
        p, R, _ = self.fk(q, qpos)
        return jnp.linalg.norm(target_pos - p), jnp.linalg.norm(rot_error(target_R, R))

    def solve_from(self, starts, target_pos, target_quat, q0=None, qpos=None) -> IKResult:
        """IK from the given starts (K, n) to one target; jittable and vmappable."""
        cfg = self.cfg
        starts = jnp.clip(jnp.asarray(starts, jnp.float32), self.lo, self.hi)
        q0 = starts[0] if q0 is None else jnp.asarray(q0, jnp.float32)
        target_pos = jnp.asarray(target_pos, jnp.float32)
        Rt = quat_to_mat(jnp.asarray(target_quat, jnp.float32))

        def one(q):
            def it(q, _):
                p, R, J = self.fk(q, qpos)
                e = jnp.concatenate([target_pos - p, rot_error(Rt, R)])
                return jnp.clip(q + dls_step(J, e, cfg, jnp), self.lo, self.hi), None
            q, _ = jax.lax.scan(it, q, None, length=cfg.iters)
            pe, re = self.errors(q, target_pos, Rt, qpos)
            return q, pe, re

        q, pe, re = jax.vmap(one)(starts)
        within = jnp.all((q >= self.lo - 1e-6) & (q <= self.hi + 1e-6), -1)
        ok = (pe < cfg.pos_tol) & (re < cfg.rot_tol) & within
        k = select_restart(q, q0, pe, re, ok, cfg, jnp)
        return IKResult(q=q[k], success=ok[k], pos_err=pe[k], rot_err=re[k], restart=k)

    def starts(self, key, q0, target_pos):
        """K starts (see `start_configs`)."""
        u = jax.random.uniform(key, (self.cfg.restarts - 1, self.n), minval=-1.0, maxval=1.0)
        return start_configs(self, u, jnp.asarray(q0, jnp.float32), jnp.asarray(target_pos, jnp.float32), jnp)

    def solve(self, key, q0, target_pos, target_quat, qpos=None) -> IKResult:
        return self.solve_from(self.starts(key, q0, target_pos), target_pos, target_quat, q0=q0, qpos=qpos)

    @functools.cached_property
    def solve_batch(self):
        """jit(vmap(solve)) over keys, start configurations and targets (leading batch axis)."""
        return jit(jax.vmap(lambda k, q0, p, quat: self.solve(k, q0, p, quat)))


# ---------------------------------------------------------------- C MuJoCo on the host
class HostIK:
    """The same solver in C MuJoCo and numpy (float64), one target at a time."""

    def __init__(self, model: mujoco.MjModel, joints, site: str, config: IKConfig = IKConfig()):
        self.cfg = config
        self.model = model
        self.data = mujoco.MjData(model)
        self.qadr, self.dadr, self.lo, self.hi = _joint_info(model, joints)
        self.site = model.site(site).id
        self.n = len(joints)
        self.slide_x0 = _slide_x0(model, joints[0])
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))

    def fk(self, q, qpos=None):
        m, d = self.model, self.data
        d.qpos[:] = m.qpos0 if qpos is None else qpos
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, self._jp, self._jr, self.site)
        J = np.concatenate([self._jp[:, self.dadr], self._jr[:, self.dadr]])
        return d.site_xpos[self.site].copy(), d.site_xmat[self.site].reshape(3, 3).copy(), J

    def solve_from(self, starts, target_pos, target_quat, q0=None, qpos=None) -> IKResult:
        cfg = self.cfg
        starts = np.clip(np.asarray(starts, float), self.lo, self.hi)
        q0 = starts[0] if q0 is None else np.asarray(q0, float)
        target_pos = np.asarray(target_pos, float)
        Rt = quat_to_mat(np.asarray(target_quat, float), np)
        qs, pes, res = [], [], []
        for q in starts:
            q = q.copy()
            for _ in range(cfg.iters):
                p, R, J = self.fk(q, qpos)
                e = np.concatenate([target_pos - p, rot_error(Rt, R, np)])
                q = np.clip(q + dls_step(J, e, cfg, np), self.lo, self.hi)
            p, R, _ = self.fk(q, qpos)
            qs.append(q)
            pes.append(np.linalg.norm(target_pos - p))
            res.append(np.linalg.norm(rot_error(Rt, R, np)))
        q, pe, re = np.array(qs), np.array(pes), np.array(res)
        within = np.all((q >= self.lo - 1e-6) & (q <= self.hi + 1e-6), -1)
        ok = (pe < cfg.pos_tol) & (re < cfg.rot_tol) & within
        k = int(select_restart(q, q0, pe, re, ok, cfg, np))
        return IKResult(q=q[k], success=bool(ok[k]), pos_err=float(pe[k]), rot_err=float(re[k]), restart=k)

    def starts(self, rng: np.random.Generator, q0, target_pos):
        u = rng.uniform(-1.0, 1.0, (self.cfg.restarts - 1, self.n))
        return start_configs(self, u, np.asarray(q0, float), np.asarray(target_pos, float), np)

    def solve(self, rng: np.random.Generator, q0, target_pos, target_quat, qpos=None) -> IKResult:
        return self.solve_from(self.starts(rng, q0, target_pos), target_pos, target_quat, q0=q0, qpos=qpos)

    def solve_each(self, starts, target_pos, target_quat, qpos=None) -> list[IKResult]:
        """Every start's own result (`solve_from` of it alone; `restart` its row): for a caller that
        must pass over some successful ones that `solve_from` would pick (the motion planner passes
        over those whose joint configuration collides)."""
        return [self.solve_from(s[None], target_pos, target_quat, qpos=qpos).replace(restart=k)
                for k, s in enumerate(np.asarray(starts, float))]


# ---------------------------------------------------------------- reachability (before IK)
@dataclasses.dataclass(frozen=True)
class Reach:
    """Where an arm's grasp site can be: within `radius` of the shoulder point, whose x runs over
    the slide range, and with z in [z_min, z_max] (world frame)."""
    shoulder: tuple[float, float, float]    # shoulder point at slide 0
    x_range: tuple[float, float]            # the shoulder's x over the slide range
    radius: float
    z_min: float
    z_max: float

    def ok(self, point, xp=jnp):
        p = xp.asarray(point)
        sx = xp.clip(p[..., 0], self.x_range[0], self.x_range[1])
        d = xp.sqrt((p[..., 0] - sx) ** 2 + (p[..., 1] - self.shoulder[1]) ** 2 + (p[..., 2] - self.shoulder[2]) ** 2)
        return (d <= self.radius) & (p[..., 2] >= self.z_min) & (p[..., 2] <= self.z_max)


SHOULDER_Z = {"ur5e": 0.1625, "panda": 0.333}      # the second joint's height above the base


def reach_of(arm, z_min: float = 0.0, samples: int = 4000, seed: int = 0) -> Reach:
    """The reach region of an `ArmInfo`: its radius is the largest shoulder-to-site distance over
    random configurations within the limits (C MuJoCo, a few ms); z_min is the table top."""
    radius = _reach_radius(arm.kind.name, arm.gripper, samples, seed)
    sh = (arm.pos[0], arm.pos[1], arm.pos[2] + SHOULDER_Z[arm.kind.name])
    return Reach(sh, (sh[0] - models.SLIDE_RANGE, sh[0] + models.SLIDE_RANGE), radius, z_min, sh[2] + radius)


@functools.lru_cache(maxsize=None)
def _reach_radius(kind_name: str, gripper: str, samples: int, seed: int) -> float:
    kind = models.KINDS[kind_name]
    m = mujoco.MjModel.from_xml_string(models.standalone_xml(kind, gripper=gripper))
    d = mujoco.MjData(m)
    site = m.site("arm/grasp_site").id
    rng = np.random.default_rng(seed)
    lo, hi = np.array(kind.limits).T
    sh = np.array([0.0, 0.0, SHOULDER_Z[kind_name]])
    best = 0.0
    for _ in range(samples):
        d.qpos[1:] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(m, d)
        best = max(best, float(np.linalg.norm(d.site_xpos[site] - sh)))
    return best


def make_ik(arm, config: IKConfig = IKConfig(), host: bool = False):
    """An IK solver for an `ArmInfo` on its standalone model (the same kinematics as in its scene)."""
    model = mujoco.MjModel.from_xml_string(arm.standalone_xml())
    return (HostIK if host else MjxIK)(model, arm.joints, arm.site, config)
