"""DV-RoCoBench (Sweep Floor, Make Sandwich, Sort Cubes; 14 levels) simulated in MuJoCo / MJX.

The levels and profiles (`profiles.py`) are pure Python; a family's module, and MuJoCo with it,
is imported only when one of its tasks is made."""

from readjax.envs.rocobench.profiles import ARM_FAMILIES, LEVELS, PROFILES

__all__ = ["ARM_FAMILIES", "LEVELS", "PROFILES"]
