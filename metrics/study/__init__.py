"""The paper's study: `python -m metrics.study` (`run`; training of its rows in `training`), the
paper's record (`paper_record`: every Table I / II cell) and the computed verdicts (`paper`),
the verdict pages (`verdict_pages`; `rewrite` for `--from-json`), row labels (`labels`), plots,
the MTP rows (`modal`), context subsets of test samples (`context_subsets`), and the README's
results table (`python -m metrics.study.results_table`)."""
