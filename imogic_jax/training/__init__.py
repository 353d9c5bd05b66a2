"""Training: the configuration, the loop, checkpoints, metrics, figures and videos."""
