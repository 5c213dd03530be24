"""Models: the per-frame CNNs, the MS-TCN level localiser, frame scoring, and their checkpoints."""
