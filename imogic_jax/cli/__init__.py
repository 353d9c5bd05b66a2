"""Command-line entry points: `imogic-train`, `imogic-report`, `imogic-hold-stability`.

From a checkout, `python -m experiments.train`, `.report` and `.hold_stability` run the same.
"""
