"""A small critic trained here on the expert's data (the paper's Overcooked setting), for the tests
that need a real one."""

import jax

from readjax.critic import collect, text_encoder
from readjax.critic.model import ModelConfig
from readjax.critic.score import Critic
from readjax.critic.train import TrainConfig, fit


def train_expert_critic(env, episodes: int, steps: int, batch: int, directory):
    """(Critic, its Dataset): `episodes` expert episodes, `steps` Adam steps at `batch`."""
    cfg = collect.CollectConfig(behavior="expert")
    data = collect.collect(env, jax.random.key(0), episodes, cfg)
    table = text_encoder.action_table(env)
    params, _ = fit(data, table, ModelConfig(), TrainConfig(steps=steps, chunk=1500, batch=batch), directory,
                    progress=False)
    return Critic(env, params, table, cfg.gamma), data


# The one expert critic of the suite's planning and calibration tests (big enough for the planning
# tests' significance claims): trained once per session, saved as train_critic saves one.
EPISODES, STEPS, BATCH = 6000, 3000, 256


def save_expert_critic(env, directory) -> None:
    """`train_expert_critic` at the sizes above, saved in `directory` (critic.json last)."""
    import dataclasses

    import numpy as np

    from readjax.critic import score
    critic, data = train_expert_critic(env, EPISODES, STEPS, BATCH, directory / "ckpt")
    meta = dict(score.task_config(env), gamma=critic.gamma, model=dataclasses.asdict(ModelConfig()),
                feature_dim=int(data.features.shape[1]), behavior="expert", note="kept")
    score.save(directory / "critic", critic.params, np.asarray(critic.table), meta)
