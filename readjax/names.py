"""The names that the commands' options take, importable without jax.

Their owners (the task registry `readjax.envs`, `readjax.planning.methods`,
`readjax.critic.collect`) import jax through their packages, and a command's --help must not wait
seconds for it (readjax.config). The method ids are defined here only; the others are copies that
tests/test_cli.py checks against their owners.
"""

from __future__ import annotations

from typing import Literal

# The planning methods (readjax.planning.methods makes each one's planner): evaluate's --method choices
METHODS = ("read-j", "read-s", "read-j-single", "read-s-single", "central", "roco", "roco-l", "roco-p", "react",
           "reflexion", "mindagent", "llm-policy")
Method = Literal[METHODS]
NEEDS_CRITIC = frozenset({"read-j", "read-s", "read-j-single", "read-s-single"})    # the ReAd methods

# readjax.critic.collect.Behavior: train_critic's --behavior choices
Behavior = Literal["eps-expert", "expert", "random", "llm"]

# readjax.envs.rocobench.profiles.LEVELS: the registered DV-RoCoBench tasks, FAMILY/LEVEL
LEVELS = {
    "sweep": ("Y1_G1", "Y1_G2", "Y2_G2", "Y2_G3", "Y3_G3"),
    "sandwich": ("recipe1", "recipe2", "recipe3", "recipe4"),
    "sort": ("sort1", "sort2", "sort3", "sort4", "sort5"),
}
