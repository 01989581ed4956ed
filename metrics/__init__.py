"""Scoring and the commands that put predictors and runs together: displacement errors, offline
evaluation, the paper's study, architecture cost, closed-loop batches, replay and the demo.
Each command is `python -m metrics.<name> --help`."""

__all__ = [
    "architecture",
    "batch",
    "closed_loop",
    "demo",
    "displacement",
    "evaluate",
    "figure6",
    "replay",
    "study",
]
