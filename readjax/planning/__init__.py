"""LLM planning: backends (`llm/`), prompts, the ReAd planners and the paper's baselines, and the
episode runner whose records give SR / ES / NQ and train critics on the planner's own data."""
