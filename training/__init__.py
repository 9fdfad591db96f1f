"""Training code: surrogate datasets and models (``training.surrogate*``), RL policies (``training.policy``)."""
