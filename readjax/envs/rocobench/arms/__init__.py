"""Robot arms for the tabletop tasks: models, scenes with arms, batched IK."""
