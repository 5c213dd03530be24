"""Training recipes (outside the model code): the frame CNN, the fusion localisers, the facet classifier."""
