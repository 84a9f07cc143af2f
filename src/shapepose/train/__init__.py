"""Training of both networks: Stage I (embedding), Stage II (regressor) and their per-epoch log."""
