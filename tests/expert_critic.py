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
