"""Training recipes (kept outside the model code): the frame CNN, and later the fusion network."""
