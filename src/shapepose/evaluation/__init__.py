"""Evaluation with the standard protocol: a trained regressor's predictions and their metrics."""
