"""Method ids (the --method values of experiments.evaluate) and the planner each one makes.
"llm-policy" is the critic's data-collection policy (`central.LLMPolicy`), not one of the paper's
compared methods."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

from readjax import names
from readjax.envs.base import Task
from readjax.planning.advantage_planners import ReAdJ, ReAdS
from readjax.planning.central import CentralPlan, LLMPolicy
from readjax.planning.llm.base import Backend
from readjax.planning.mindagent import MindAgent
from readjax.planning.planner import Planner, PlannerConfig
from readjax.planning.react import ReAct
from readjax.planning.reflexion import Reflexion
from readjax.planning.roco import RoCo, RoCoL, RoCoP

if TYPE_CHECKING:
    from readjax.critic.score import Critic

PLANNERS = {       # each id of readjax.names.METHODS (the one list, jax-free) -> its planner
    "read-j": ReAdJ,
    "read-s": ReAdS,
    "read-j-single": functools.partial(ReAdJ, single_step=True),
    "read-s-single": functools.partial(ReAdS, single_step=True),
    "central": CentralPlan,
    "roco": RoCo,
    "roco-l": RoCoL,
    "roco-p": RoCoP,
    "react": ReAct,
    "reflexion": Reflexion,
    "mindagent": MindAgent,
    "llm-policy": LLMPolicy,     # the critic's data-collection policy (train_critic --behavior llm)
}
if set(PLANNERS) != set(names.METHODS):
    raise ImportError(f"readjax.names.METHODS and the planners differ: {set(PLANNERS) ^ set(names.METHODS)}")
METHODS = {m: PLANNERS[m] for m in names.METHODS}      # in the names' order
NEEDS_CRITIC = names.NEEDS_CRITIC


class UnknownMethodError(KeyError):
    def __str__(self):
        return self.args[0]


def make(method: str, env: Task, llm: Backend, critic: Critic | None = None,
         cfg: PlannerConfig | None = None) -> Planner:
    if method not in METHODS:
        raise UnknownMethodError(f"unknown method {method!r}; the methods are {', '.join(METHODS)}")
    return METHODS[method](env, llm, critic, cfg or PlannerConfig())
