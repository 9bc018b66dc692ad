"""The ReAd critic: batched data collection, subset heads trained by Monte-Carlo regression,
jitted advantage scoring. `critic = readjax.critic.load(DIR)`."""

from readjax.critic.score import Critic, load

__all__ = ["Critic", "load"]
