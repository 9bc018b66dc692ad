"""Offscreen images of a tabletop scene with MuJoCo's renderer.

OpenGL comes from EGL by default (Mesa's software EGL on a CPU machine, the driver's on a GPU),
or from OSMesa with ``MUJOCO_GL=osmesa``. Where neither works, `render` raises
`RenderUnavailable` with the reason, and callers (the demo's GIF, tests) skip cleanly.
"""

from __future__ import annotations

import ctypes.util
import os

import numpy as np


class RenderUnavailable(RuntimeError):
    """No offscreen OpenGL context could be made here."""


_RENDERERS: dict = {}


def import_mujoco():
    """`import mujoco` with an offscreen OpenGL backend named first: EGL, else OSMesa, whichever is
    installed, unless the user set MUJOCO_GL. MuJoCo reads MUJOCO_GL once, at its first import, so
    the tabletop modules import it through here (with MUJOCO_GL=egl and no libEGL the import itself
    would fail). Nothing else in readjax sets MUJOCO_GL."""
    if "MUJOCO_GL" not in os.environ:
        for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
            if ctypes.util.find_library(lib):
                os.environ["MUJOCO_GL"] = backend
                break
    import mujoco
    return mujoco


def render(env, state, width: int = 480, height: int = 360) -> np.ndarray:
    return render_data(env, env.mj_data(state), width, height)


def render_data(env, data, width: int = 480, height: int = 360) -> np.ndarray:
    """An image of C MuJoCo data of `env`'s scene (used mid-motion by `step_host(frames=...)`)."""
    mujoco = import_mujoco()
    key = (id(env.mj_model), width, height)
    if key not in _RENDERERS:
        try:
            _RENDERERS[key] = mujoco.Renderer(env.mj_model, height, width)
        except Exception as e:  # no display, no EGL/OSMesa library, no context
            raise RenderUnavailable(
                f"offscreen rendering is not available (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): "
                f"{type(e).__name__}: {e}. Install Mesa's EGL (libegl-mesa0) or OSMesa (libosmesa6) "
                "and set MUJOCO_GL=egl or osmesa.") from e
    r = _RENDERERS[key]
    r.update_scene(data, camera="overview")
    return r.render().copy()
