"""Offscreen images of a tabletop scene with MuJoCo's renderer.

OpenGL comes from EGL by default (Mesa's software EGL on a CPU machine, the driver's on a GPU),
or from OSMesa with ``MUJOCO_GL=osmesa``. Where neither works, `render` raises
`RenderUnavailable` with the reason, and callers (the demo's GIF, tests) skip cleanly.
"""

from __future__ import annotations

import os
import weakref

import numpy as np

from readjax.envs.rocobench.mujoco_setup import import_mujoco


class RenderUnavailable(RuntimeError):
    """No offscreen OpenGL context could be made here."""


# Made on first use (no OpenGL context can be made before an image is asked for) and kept for
# as long as their owner lives: renderers per task object or arms verifier, {(width, height): it};
# the arm scene's image model per arms verifier.
_RENDERERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_ARM_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def render(env, state, width: int = 480, height: int = 360) -> np.ndarray:
    """An image of a task's state."""
    return render_data(env, env.mj_data(state), width, height)


def render_arms(env, arms, state, width: int = 480, height: int = 360) -> np.ndarray:
    """An image of the state of a task with arms (`arms`: its `arms.verify.ArmVerifier`), the
    arms at `state.arm_q`."""
    return render_data(env, arm_data(arms, state.arm_q, state.qpos, state.mocap, state.eq), width, height,
                       arms=arms)


def arm_model(arms):
    """The arm scene of a task's verifier `arms` for images: its arms (Sweep's tools on their
    grippers) and objects, the mocap end-effectors' stand-in geoms hidden (the arms take their place)."""
    if arms not in _ARM_MODELS:
        mujoco = import_mujoco()
        m = mujoco.MjModel.from_xml_string(arms.scene.xml)
        mocap_geoms = m.body_mocapid[m.geom_bodyid] >= 0
        m.geom_rgba[mocap_geoms, 3] = 0.0
        _ARM_MODELS[arms] = m
    return _ARM_MODELS[arms]


def arm_data(arms, arm_q, obj_qpos, mocap, eq):
    """C MuJoCo data of the arm scene: the arms at `arm_q` (nq_arms,), the objects at `obj_qpos`."""
    mujoco = import_mujoco()
    m = arm_model(arms)
    d = mujoco.MjData(m)
    d.qpos[:] = arms.space.qpos(np.asarray(arm_q, float), np.asarray(obj_qpos, float))
    d.mocap_pos[:] = np.asarray(mocap)
    d.eq_active[:] = np.asarray(eq)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)          # the camera and lights (mj_kinematics leaves them)
    return d


def arm_frames(env, arms, res, state, obj_final, frame_every: int = 3, width: int = 480, height: int = 360) -> list:
    """Images of an executed arm motion (`PlanResult` res, planned from `state` by `arms`, the
    task's verifier): the arms along
    the planned path, each held object at its gripper (its grasp pose), objects riding in a tool
    following it until it lets go; the others where they lay, and once let go where the step's
    physics left them (`obj_final`: the new state's qpos). As many images as the physics substeps
    would give at `frame_every`."""
    from readjax.envs.rocobench.arms import collision
    from readjax.envs.rocobench.physics import SUBSTEPS
    v, mujoco, m = arms, import_mujoco(), arm_model(arms)
    sp = v.space
    obj, final = np.asarray(state.qpos, float).copy(), np.asarray(obj_final, float)
    d = arm_data(arms, state.arm_q, obj, state.mocap, state.eq)
    site = lambda i: (d.site_xpos[sp.sites[i]].copy(), d.site_xmat[sp.sites[i]].reshape(3, 3).copy())
    riding = {}                                  # object index -> (agent index, pose in its site frame)
    for k in np.nonzero(np.asarray(state.eq) & v.tool_weld)[0]:
        i, o = int(v.weld_agent[k]), int(v.weld_obj[k])
        riding[o] = (i, collision.relative_pose(*site(i), obj[7 * o:7 * o + 3], obj[7 * o + 3:7 * o + 7]))
    ends = [int(np.nonzero(res.path_plan == k)[0][-1]) if (res.path_plan == k).any() else 0
            for k in range(len(res.events))]
    rows = np.unique(np.linspace(0, len(res.path) - 1, max(1, -(-SUBSTEPS // frame_every))).round().astype(int))
    out, k = [], 0
    hold = res.holdings[0] if res.holdings else collision.Holding.none(len(sp.agents))     # no plan: already there
    for t in rows:
        while k < len(res.events) and ends[k] < t:        # the plans finished before row t
            let_go = [sp.obj_index(name) for what, name in res.events[k].values() if what == "release"]
            let_go += [o for o, (i, _) in riding.items() if sp.agents[i] in res.releases[k]]
            for o in let_go:
                obj[7 * o:7 * o + 7] = final[7 * o:7 * o + 7]
                riding.pop(o, None)
            k += 1
            hold = res.holdings[k] if k < len(res.holdings) else collision.Holding.none(len(sp.agents))
        d.qpos[:] = sp.qpos(res.path[t], obj)
        mujoco.mj_kinematics(m, d)
        moved = [(o, hold.rel[i], i) for i, o in enumerate(hold.held) if o >= 0]
        moved += [(o, rel, i) for o, (i, rel) in riding.items()]
        for o, rel, i in moved:
            obj[7 * o:7 * o + 7] = collision.apply_pose(*site(i), rel, np)
        if moved:
            d.qpos[:] = sp.qpos(res.path[t], obj)
            mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        out.append(render_data(env, d, width, height, arms=arms))
    return out


def render_data(env, data, width: int = 480, height: int = 360, arms=None) -> np.ndarray:
    """An image of C MuJoCo data of `env`'s scene (used mid-motion by `step_host(frames=...)`), or
    of the arm scene of `arms` (a task's verifier: `arm_model`)."""
    mujoco = import_mujoco()
    owner, model = (env, env.mj_model) if arms is None else (arms, arm_model(arms))
    mine = _RENDERERS.setdefault(owner, {})
    if (width, height) not in mine:
        try:
            mine[(width, height)] = mujoco.Renderer(model, height, width)
        except Exception as e:  # no display, no EGL/OSMesa library, no context
            raise RenderUnavailable(
                f"offscreen rendering is not available (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): "
                f"{type(e).__name__}: {e}. Install Mesa's EGL (libegl-mesa0) or OSMesa (libosmesa6) "
                "and set MUJOCO_GL=egl or osmesa.") from e
    r = mine[(width, height)]
    r.update_scene(data, camera="overview")
    return r.render().copy()
