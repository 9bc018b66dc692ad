"""What the arms read of the tabletop task they plan for: `TabletopTask`, the members of a
readjax.envs.rocobench.base.RocoEnv that the host verifier (verify.py) and the batched planner
(batched.py) call. A protocol, so that the arms' modules name the task's type without importing
the task's module."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import jax
    import numpy as np

    from readjax.envs.rocobench import physics, scene


class TabletopTask(Protocol):
    """A tabletop task, as its arms see it."""

    name: str
    agents: tuple[str, ...]
    spec: scene.SceneSpec

    def arm_rest(self) -> np.ndarray | None: ...
    def arm_tool_welds(self) -> np.ndarray: ...
    def arm_put_on(self, sym, a) -> jax.Array: ...
    def arm_carry(self, sym, a) -> jax.Array: ...
    def symbolic(self, state): ...
    def check(self, sym, a): ...
    def motion(self, sym, state, a) -> physics.Motion: ...
