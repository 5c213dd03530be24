"""Studies: the experiments behind the paper's tables and the project's results files — the frame-CNN
cross-validation (`cnn`, Tables II–III), the fusion study (`fusion`, Table IV), families training never
saw (`unseen`) — and the provenance header every results file carries (`provenance`)."""
