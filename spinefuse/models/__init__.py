"""Models: the per-frame vertebra/gap CNNs (and, later, the fusion network) with their checkpoints."""
