"""A new task family needs its own code and one `register` line, nothing else: a small game, its
profile and its expert are defined here, registered, and taken through `train_critic` and
`evaluate` (SIMULATED noisy-oracle) end to end, without editing a library file.

The game ("lamps"): a lamp shows one of three colours; the team scores when both agents press
that colour's button in the same step, and the lamp then changes colour. Two scores win.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import readjax.envs
from readjax.envs import plan_text
from readjax.envs.base import MOTION_FAILED, TaskProfile
from readjax.envs.compiled import host_stepping
from readjax.planning import episode_log
from readjax.planning.planner import Planner

COLOURS = ("red", "green", "blue")
ACTIONS = ("WAIT",) + tuple(f"PRESS {c}" for c in COLOURS)
WINS = 2


@struct.dataclass
class LampState:
    lamp: jax.Array      # () colour index
    score: jax.Array     # () times both pressed the lit colour
    time: jax.Array      # () steps taken


@dataclasses.dataclass(frozen=True)
class LampParams:
    horizon: int = 6


class Lamps:
    agents = ("Ann", "Ben")
    n_agents = 2
    wait_action = 0

    def __init__(self, params: LampParams = LampParams()):
        self.name, self.params = "lamps/two", params

    def action_names(self, agent=0):
        return ACTIONS

    def reset(self, key):
        return LampState(jax.random.randint(key, (), 0, 3), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def reset_random(self, key):
        k1, k2 = jax.random.split(key)
        return self.reset(k1).replace(score=jax.random.randint(k2, (), 0, WINS))

    def step(self, s, a):
        a = jnp.asarray(a, jnp.int32)
        hit = (a[0] == s.lamp + 1) & (a[1] == s.lamp + 1)
        s2 = LampState(jnp.where(hit, (s.lamp + 1) % 3, s.lamp), s.score + hit, s.time + 1)
        success = s2.score >= WINS
        return s2, hit.astype(jnp.float32), success | (s2.time >= self.params.horizon), {"success": success}

    def verify(self, s, a):
        return jnp.zeros(self.n_agents, jnp.int32)      # every button can be pressed

    def violation_text(self, violations, joint_action):
        return [f"{self.agents[i]}'s action cannot run." for i, v in enumerate(np.asarray(violations)) if v]

    def features(self, s):
        return jnp.concatenate([jax.nn.one_hot(s.lamp, 3), jnp.stack([s.score / WINS, s.time / self.params.horizon])])

    def expert(self, s):
        return jnp.stack([s.lamp + 1, s.lamp + 1]).astype(jnp.int32)

    def describe(self, s, agent=None):
        you = f"You are {self.agents[agent if isinstance(agent, int) else 0]}. " if agent is not None else ""
        return (f"{you}The lamp is {COLOURS[int(s.lamp)]}. Score {int(s.score)} of {WINS}. "
                f"Time step: {int(s.time)} of {self.params.horizon}")

    def parse(self, text, agent=None):
        def action(i, words):
            key = " ".join(words.split()).upper()
            if key not in [a.upper() for a in ACTIONS]:
                raise readjax.envs.ParseError(f"unknown action {words!r}; the actions are {', '.join(ACTIONS)}")
            return [a.upper() for a in ACTIONS].index(key)
        return plan_text.parse_plan(text, self.agents, action, agent)

    def render(self, s):
        img = np.zeros((8, 8, 3), np.uint8)
        img[..., int(s.lamp)] = 255
        return img


PROFILE = TaskProfile(
    family="lamps",
    rules=("You control {agents}. A lamp shows a colour; the team scores when both press that colour's "
           "button in the same step. Score twice within {horizon} steps."),
    action_help="PRESS <colour> presses a button, WAIT does nothing.",
    threshold=-0.05, max_replans=3, behavior="eps-expert", episodes=400)


@pytest.fixture
def lamps():
    readjax.envs.register("lamps/two", lambda **overrides: Lamps(LampParams(**overrides)), PROFILE)
    yield "lamps/two"
    readjax.envs._REGISTRY.pop("lamps/two")


@pytest.mark.slow       # 32 s on the 2-core CPU: the full suite only
def test_a_new_family_trains_a_critic_and_evaluates_end_to_end(lamps, tmp_path):
    from experiments import evaluate, train_critic

    critic_dir = tmp_path / "critic"
    metrics = train_critic.main(["--task", lamps, "--out", str(critic_dir), "--steps", "3000", "--batch", "64",
                                 "--ranking-states", "8", "--ranking-rollouts", "2", "--agreement-states", "64", "--agreement-rollouts", "8", "--progress", "false",
                                 "--wandb-mode", "disabled"])
    config = json.loads((critic_dir / "critic.json").read_text())
    assert config["task"] == lamps and config["env_params"] == {"horizon": 6}
    assert metrics["dataset_episodes"] == PROFILE.episodes            # the profile's default
    assert metrics["sign_agreement"] is not None and metrics["sign_agreement"] > 0.7

    out = tmp_path / "eval"
    rows = evaluate.main(["--task", lamps, "--method", "read-j", "read-s", "central", "--llm", "noisy-oracle:eps=0.3",
                          "--critic", str(critic_dir), "--seeds", "3", "--out", str(out), "--progress", "false"])
    assert {r["method"] for r in rows} == {"read-j", "read-s", "central"}
    episodes = episode_log.load_episodes(out / "episodes.jsonl")
    assert len(episodes) == 9 and all(e["task"] == lamps and e["simulated"] for e in episodes)
    # The profile reached the planners: ReAd's threshold in the feedback, at most 1 + 3 queries per decision.
    read_j = [e for e in episodes if e["method"] == "read-j"]
    assert all(len(s["queries"]) <= 1 + PROFILE.max_replans for e in read_j for s in e["steps"])
    assert any("-0.05" in f for e in read_j for s in e["steps"] for f in s["feedback"])


# ------------------------------------------------------------------ motion checks and arms
# A family with a host-side motion check (the tabletop tasks' robot arms) declares it in its profile
# (`TaskProfile.arms`); its task objects say whether they check (`MotionCheckedTask.checks_motion`).
# Here the lamps get "arms": made with arms=True, Ann cannot reach the blue button.


@dataclasses.dataclass(frozen=True)
class ArmLampParams(LampParams):
    arms: bool = False


class ArmLamps(Lamps):
    def __init__(self, params: ArmLampParams = ArmLampParams()):
        self.name, self.params = "armlamps/two", params

    @property
    def checks_motion(self):
        return self.params.arms

    def motion_feedback(self, state, joint_action, agents=None):
        if not self.params.arms or int(joint_action[0]) != ACTIONS.index("PRESS blue"):
            return []
        if agents is not None and 0 not in agents:
            return []
        return [MOTION_FAILED, "Ann's arm cannot reach the blue button."]


ARM_PROFILE = dataclasses.replace(PROFILE, family="armlamps", arms=True)


@pytest.fixture
def arm_lamps():
    readjax.envs.register("armlamps/two", lambda **overrides: ArmLamps(ArmLampParams(**overrides)), ARM_PROFILE)
    yield "armlamps/two"
    readjax.envs._REGISTRY.pop("armlamps/two")


def test_a_family_without_arms_has_no_motion_checks(lamps):
    from readjax.errors import UserError
    for name in (lamps, "overcooked/cramped_room"):
        env = readjax.envs.make(name)
        assert not readjax.envs.profile(name).arms and not readjax.envs.checks_motion(env)
        assert not isinstance(env, readjax.envs.MotionCheckedTask) and not host_stepping(env)
        assert Planner(env, llm=None).violations(env.reset(jax.random.key(0)), np.array([3, 3])) == []
        with pytest.raises(UserError, match=f"{name} has no robot arms"):
            readjax.envs.make_task(name, arms=True)
    assert "lamps" not in readjax.envs.arm_families() and "overcooked" not in readjax.envs.arm_families()
    # A tabletop task made without arms offers the member but does not check.
    sort = readjax.envs.make("sort/sort1")
    assert isinstance(sort, readjax.envs.MotionCheckedTask) and not readjax.envs.checks_motion(sort)


def test_a_custom_family_declaring_arms_is_treated_as_one(arm_lamps):
    readjax.envs.check_arms(arm_lamps)
    assert "armlamps" in readjax.envs.arm_families()
    blue = np.array([ACTIONS.index("PRESS blue")] * 2)
    plain = readjax.envs.make_task(arm_lamps)
    assert not readjax.envs.checks_motion(plain)
    assert Planner(plain, llm=None).violations(plain.reset(jax.random.key(0)), blue) == []
    env = readjax.envs.make_task(arm_lamps, arms=True)
    assert env.params.arms and readjax.envs.checks_motion(env) and env.profile is ARM_PROFILE
    planner = Planner(env, llm=None)
    state = env.reset(jax.random.key(0))
    assert planner.violations(state, blue) == [MOTION_FAILED, "Ann's arm cannot reach the blue button."]
    assert planner.violations(state, blue, agents=[1]) == []
    assert planner.violations(state, blue[::-1] * 0) == []


def test_a_task_that_checks_motion_needs_a_profile_with_arms():
    readjax.envs.register("lamps/armed", lambda **overrides: ArmLamps(ArmLampParams(**overrides)), PROFILE)
    try:
        assert not readjax.envs.checks_motion(readjax.envs.make("lamps/armed"))
        with pytest.raises(TypeError, match="declares no arms"):
            readjax.envs.make("lamps/armed", arms=True)
    finally:
        readjax.envs._REGISTRY.pop("lamps/armed")
