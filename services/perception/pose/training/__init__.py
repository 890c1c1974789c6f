"""Training the pose network: prepared data, losses, held-out evaluation, the run, its model card."""
