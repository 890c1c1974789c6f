"""Training the RGCN: noisy scene graphs, the relation losses, held-out figures, the run, its model card."""
