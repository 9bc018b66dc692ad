"""Robot arms for the tabletop tasks (issue 16): models, scenes with arms, batched IK."""
