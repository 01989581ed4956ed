"""Scoring and the commands that put predictors and runs together.

Rooms: `scoring` (displacement errors, the bootstrap, `EvalResult`, closed-loop scores, realism
features, predictor colours), `study` (the paper's study, `python -m metrics.study`), `figure6`
(the paper's Figure 6, `python -m metrics.figure6`), `closed_loop` (one run, batches, paired
comparisons, the sensitivity sweep) and `architecture` (Table I's cost columns,
`python -m metrics.architecture`). Commands on top: `evaluate`, `compare_offline`, `replay`,
`batch`, `tracker_consistency`, `realism`, `pedestrian_models` and `demo`, each
`python -m metrics.<name> --help`. Submodules load on use (torch is heavy).
"""

__all__ = [
    "architecture",
    "batch",
    "closed_loop",
    "compare_offline",
    "demo",
    "evaluate",
    "figure6",
    "pedestrian_models",
    "realism",
    "replay",
    "scoring",
    "study",
    "tracker_consistency",
]
