"""Evaluation: batched closed-loop rollouts through TorchRL, per-episode CSVs, aggregates, videos."""
