"""The constant-velocity baseline of the standalone tool: each target keeps the velocity of its
last observed step for pred_len frames. A trained Social-LSTM should beat it; on the ETH/UCY
leave-one-out folds it often does not, so `api.evaluate` and the `--scenes` CLI report both."""

from __future__ import annotations

import numpy as np

from predictor.baselines.social_lstm.config import SocialLSTMConfig
from predictor.baselines.social_lstm.windows import Windows, score_windows

__all__ = ["cv_rollout_windows", "evaluate_cv_windows"]


def cv_rollout_windows(windows: Windows, config: SocialLSTMConfig) -> np.ndarray:
    """(B, pred_len, 2) float64 metres: the target (column 0) moves on from its last observed
    frame (obs_len - 1) at the velocity between it and the latest earlier valid frame (per
    frame, so dt_s cancels); a target with no earlier valid frame stands still.

    Raises ValueError when a window has fewer than obs_len frames.
    """
    obs = config.obs_len
    if windows.xy_m.shape[1] < obs:
        raise ValueError(f"cv_rollout_windows: windows of {windows.xy_m.shape[1]} frames, need "
                         f"obs_len {obs}")
    xy = windows.xy_m[:, :obs, 0].astype(np.float64)  # (B, obs, 2)
    valid = windows.valid[:, :obs - 1, 0]  # (B, obs-1) the frames before the last observed
    back = np.argmax(valid[:, ::-1], axis=1)  # (B,) frames back from obs-2 to the latest valid
    has = valid.any(axis=1)
    prev = obs - 2 - back
    b = np.arange(len(xy))
    gap = (obs - 1 - prev).astype(np.float64)[:, None]
    vel = np.where(has[:, None], (xy[:, -1] - xy[b, prev]) / gap, 0.0)  # (B, 2) metres / frame
    steps = np.arange(1, config.pred_len + 1, dtype=np.float64)[None, :, None]
    return xy[:, -1][:, None] + vel[:, None] * steps


def evaluate_cv_windows(windows: Windows, config: SocialLSTMConfig) -> dict:
    """{ade_m, fde_m, count} of the constant-velocity baseline over windows whose future is
    fully valid (as `train.evaluate_windows`; NaN and 0 when there is none)."""
    return score_windows(windows, cv_rollout_windows(windows, config), config.obs_len)
