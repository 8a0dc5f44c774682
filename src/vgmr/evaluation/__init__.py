"""Evaluation: the closed-loop harness, result summaries with 95 % intervals."""
