"""Scores: displacement errors per horizon (`displacement`), the one actor-clustered bootstrap and
its sample / actor keys (`bootstrap`), the typed evaluation result and its tables (`eval_result`,
`eval_report`), closed-loop scores (`closed_loop`), the motion features of the realism protocol
(`realism_features`, with the real-data statistics in `realism_reference.json`) and predictor
colours for recordings (`palette`)."""
