"""The ReAd critic: batched data collection, subset heads trained by Monte-Carlo regression,
jitted advantage scoring. `critic = readjax.critic.load(DIR)` (CriticFileError names a damaged
file, CriticMismatch what differs from the task)."""

from readjax.critic.score import Critic, CriticFileError, CriticMismatch, load

__all__ = ["Critic", "CriticFileError", "CriticMismatch", "load"]
