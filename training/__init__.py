"""Residual RL, the evaluation harness, scenarios, plots and the human baseline data."""
