"""Rerun recordings: the `log_*` functions (`log`) and the per-tick closed-loop recorder (`recorder`)."""
