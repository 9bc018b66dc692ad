"""The ReAd critic: batched data collection, subset heads trained by Monte-Carlo regression,
jitted advantage scoring. `critic = readjax.critic.load(DIR)` (CriticFileError names a damaged
file, CriticMismatch what differs from the task).

The names below come from readjax.critic.score at their first use: it imports jax (seconds), and
the package is also the home of jax-free modules that a command's --help imports (its config,
readjax.critic.pipeline)."""

__all__ = ["Critic", "CriticArrays", "CriticFileError", "CriticMismatch", "load"]


def __getattr__(name: str):
    if name in __all__:
        from readjax.critic import score
        return getattr(score, name)
    raise AttributeError(f"module 'readjax.critic' has no attribute {name!r}")
