"""Scores: displacement errors and the actor-clustered bootstrap (`displacement`), closed-loop scores (`closed_loop`), predictor colours (`palette`)."""
