"""readjax: ReAd (Reinforced Advantage feedback) for LLM planners in multi-agent tasks, in JAX."""

__version__ = "0.1.0"
