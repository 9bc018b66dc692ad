"""Method ids (the --method values of experiments.evaluate) and the planner each one makes."""

from __future__ import annotations

import functools

from readjax.planning.central import CentralPlan
from readjax.planning.mindagent import MindAgent
from readjax.planning.react import ReAct
from readjax.planning.read import ReAdJ, ReAdS
from readjax.planning.reflexion import Reflexion
from readjax.planning.roco import RoCo, RoCoL, RoCoP

METHODS = {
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
}
NEEDS_CRITIC = {"read-j", "read-s", "read-j-single", "read-s-single"}


class UnknownMethodError(KeyError):
    def __str__(self):
        return self.args[0]


def make(method: str, env, llm, critic=None, cfg=None):
    if method not in METHODS:
        raise UnknownMethodError(f"unknown method {method!r}; the methods are {', '.join(METHODS)}")
    from readjax.planning.planner import PlannerConfig
    return METHODS[method](env, llm, critic, cfg or PlannerConfig())
