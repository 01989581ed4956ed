"""The paper's Figure 6 at red onsets: `python -m metrics.figure6` (`run`), red-onset events (`red_onset`), their scores (`scores`) and drawings (`draw`)."""
