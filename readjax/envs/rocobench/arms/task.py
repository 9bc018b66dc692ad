"""What the arms read of the tabletop task they plan for: `ArmedTask`, the members of a
readjax.envs.rocobench.base.RocoEnv that the host verifier (verify.py) and the batched planner
(batched.py) call. A protocol, so that the arms' modules name the task's type without importing
the task's module (which builds them)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import jax
    import numpy as np

    from readjax.envs.rocobench import physics, scene


class ArmedTask(Protocol):
    """A tabletop task made with arms, as its arms see it."""

    name: str
    agents: tuple[str, ...]
    spec: scene.SceneSpec

    @property
    def arms(self) -> Any: ...            # the host verifier (verify.ArmVerifier) of the task

    def arm_rest(self) -> np.ndarray | None: ...
    def arm_tool_welds(self) -> np.ndarray: ...
    def arm_put_on(self, sym, a) -> jax.Array: ...
    def arm_carry(self, sym, a) -> jax.Array: ...
    def symbolic(self, state): ...
    def check(self, sym, a): ...
    def motion(self, sym, state, a) -> physics.Motion: ...
