"""Running experiments: one seed's loop, run plans, grids, backends, logs and checkpoints."""
