"""Evaluation with the standard protocol: metrics, retrieval and inference on crops."""
