"""Training runtime shared by both stages: device, precision, seeding, checkpoints, logging."""
