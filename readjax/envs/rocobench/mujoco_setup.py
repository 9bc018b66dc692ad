"""MuJoCo's one set-up: its offscreen OpenGL backend, chosen before its first import. A leaf:
every tabletop module imports MuJoCo through `import_mujoco`, and this imports nothing of readjax."""

from __future__ import annotations

import ctypes.util
import os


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
