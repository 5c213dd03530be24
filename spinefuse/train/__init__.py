"""Training recipes (outside the model code): the frame CNN and the fusion localisers (the facet classifier
is trained in `spinefuse.facet.train`)."""
