"""Training: one trainer for every variant, with its optimizer, checkpoints, logging and DDP helpers."""
