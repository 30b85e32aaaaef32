"""Evaluation of a finished run: similarity to references, centring, robustness, the report."""
