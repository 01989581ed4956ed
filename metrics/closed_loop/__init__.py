"""Closed-loop runs: one run and its scores (`run`), batches over scenarios x seeds x predictors
(`batch`, `python -m metrics.batch`; execution in `batch_exec`), paired comparisons (`compare`,
`python -m metrics.closed_loop.compare`) and the sensitivity sweep of degraded oracles
(`sensitivity`, its page `sensitivity_page`, and `sensitivity_causes`)."""
