"""DV-RoCoBench (Sweep Floor, Make Sandwich, Sort Cubes; 14 levels) simulated in MuJoCo / MJX.

Modules are imported lazily by `make`, so importing the registry does not build scenes.
"""

from __future__ import annotations

import ctypes.util
import os

# MuJoCo picks its OpenGL backend when it is first imported: headless EGL (else OSMesa) unless the
# user chose. With MUJOCO_GL=egl and no libEGL, `import mujoco` itself fails, so only name what is here.
if "MUJOCO_GL" not in os.environ:
    for _backend, _lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(_lib):
            os.environ["MUJOCO_GL"] = _backend
            break

LEVELS = {
    "sweep": ("Y1_G1", "Y1_G2", "Y2_G2", "Y2_G3", "Y3_G3"),
    "sandwich": ("recipe1", "recipe2", "recipe3", "recipe4"),
    "sort": ("sort1", "sort2", "sort3", "sort4", "sort5"),
}


def make(family: str, level: str, **overrides):
    """`readjax.envs.make("<family>/<level>", horizon=...)` lands here."""
    import importlib
    module = importlib.import_module(f"readjax.envs.rocobench.{family}")
    return module.make(level, **overrides)
