"""The standalone API on your own trajectories: `fit`, `predict`, `constant_velocity` and
`evaluate` take scenes (see `scenes.as_scenes`: Scenes, rows arrays of (frame, agent_id, x, y) in
metres, rows with a scene column, scene file or folder paths); agents of different scenes are
never neighbours. `evaluate` scores the constant-velocity baseline beside the model.
docs/social_lstm.md has the leave-one-out protocol on the ETH/UCY files."""

from __future__ import annotations

import numpy as np

from predictor.baselines.social_lstm.config import ETH_UCY, SocialLSTMConfig, TrainConfig
from predictor.baselines.social_lstm.constant_velocity import (cv_rollout_windows,
                                                               evaluate_cv_windows)
from predictor.baselines.social_lstm.model import SocialLSTM, new_model
from predictor.baselines.social_lstm.scenes import Scene, as_scenes, is_many, last_frames
from predictor.baselines.social_lstm.train import (FitResult, evaluate_windows, rollout_windows,
                                                   train_windows)
from predictor.baselines.social_lstm.windows import Windows, crop_windows, windows_from_scenes

__all__ = ["fit", "predict", "constant_velocity", "evaluate", "score_windows_with_cv",
           "format_scores"]


def fit(trajectories, config: SocialLSTMConfig = ETH_UCY, *, epochs: int, seed: int | None,
        val=None, scene=None, stride: int = 1, batch_size: int = 64, lr: float = 3e-3,
        lr_schedule: str = "constant", patience: int | None = None, keep_best: bool = True,
        teacher_forcing: bool = False, bucket: bool = True, progress: bool = False) -> FitResult:
    """Train a new Social-LSTM on the training scenes `trajectories` (`scene`: their scene
    column, if rows; or scene file / folder paths, see `as_scenes`).

    Windows: every start on a `stride` grid of each scene, every agent present in all
    obs_len + pred_len frames as a target. `val`: validation scenes (anything `as_scenes`
    takes); with them every epoch logs val ADE / FDE, the model ends on the best epoch's weights
    (keep_best) and `patience` stops after that many epochs without improvement. The other
    options are `TrainConfig`'s; progress=True shows a bar over the windows (windows / s).
    Returns a FitResult (model, per-epoch history, best_epoch, stopped_early, train_windows,
    val_windows). Raises ValueError on bad rows or options, or when no agent of the training
    (or validation) scenes spans a window.
    """
    settings = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, lr_schedule=lr_schedule,
                           teacher_forcing=teacher_forcing, bucket=bucket, patience=patience,
                           keep_best=keep_best)
    train = _windows(as_scenes(trajectories, scene=scene), config, stride, "training")
    val_windows = None if val is None else _windows(as_scenes(val), config, stride, "validation")
    model = new_model(config, seed=seed)
    return train_windows(model, train, settings, seed=seed, val=val_windows, progress=progress)


def _windows(scenes: list[Scene], config: SocialLSTMConfig, stride: int, what: str) -> Windows:
    windows = windows_from_scenes(scenes, config, stride=stride)
    if len(windows) == 0:
        raise ValueError(f"{what} scenes: no agent is present for {config.seq_len} consecutive "
                         f"frames")
    return windows


def predict(model: SocialLSTM, observed, *, scene=None):
    """Predict every agent present at the last frame of each observed scene.

    Uses the last obs_len frames of each scene; earlier missing frames of an agent are masked.
    Returns {agent_id: (pred_len, 2) float64 metres} for one scene (a Scene, one rows array or
    one file), a list of such dicts for a list of scenes or a folder, and {scene label: dict}
    for rows with a scene column. Raises ValueError / FileNotFoundError as `as_scenes`.
    """
    cfg = model.config
    return _per_agent(observed, scene, cfg,
                      lambda w: rollout_windows(model, w, bucket=True))


def constant_velocity(observed, config: SocialLSTMConfig = ETH_UCY, *, scene=None):
    """The constant-velocity baseline, shaped as `predict`: every agent present at the last
    frame of each observed scene keeps the velocity of its last observed step (from its latest
    earlier frame within the last `config.obs_len`; standing still without one) for
    `config.pred_len` frames. Raises ValueError / FileNotFoundError as `as_scenes`."""
    return _per_agent(observed, scene, config, lambda w: cv_rollout_windows(w, config))


def _per_agent(observed, scene, cfg: SocialLSTMConfig, rollout):
    """Observed windows of every scene's agents present at its last frame, `rollout`(Windows)
    -> (K, pred_len, 2), split back into per-scene {agent_id: positions} dicts."""
    scenes = as_scenes(observed, scene=scene)
    parts, targets = [], []
    for s in scenes:
        xy, valid = last_frames(s.xy_m, s.valid, cfg.obs_len)
        targets.append(np.flatnonzero(valid[-1]))
        parts.append(crop_windows(xy, valid, targets[-1], cfg.obs_len - 1, cfg))
    pred = rollout(Windows.concat(parts, cfg, cfg.obs_len))
    out, k = [], 0
    for s, t in zip(scenes, targets):
        out.append({s.agent_ids[j].item(): pred[k + i] for i, j in enumerate(t)})
        k += len(t)
    if scene is not None:
        return {s.name: d for s, d in zip(scenes, out)}
    return out if is_many(observed) else out[0]


def evaluate(model: SocialLSTM, scenes, *, stride: int = 1, scene=None,
             verbose: bool = False) -> dict:
    """{ade_m, fde_m, count, cv_ade_m, cv_fde_m} over every window of the scenes (windows as in
    `fit`): observe obs_len frames of each target present in all obs_len + pred_len frames,
    score its pred_len predicted positions in metres, and those of the constant-velocity
    baseline (`constant_velocity`) on the same windows. NaN and 0 when no agent spans a
    window. verbose=True prints them side by side (`format_scores`). Raises ValueError /
    FileNotFoundError as `as_scenes`."""
    windows = windows_from_scenes(as_scenes(scenes, scene=scene), model.config, stride=stride)
    scores = score_windows_with_cv(model, windows)
    if verbose:
        print(format_scores(scores))
    return scores


def score_windows_with_cv(model: SocialLSTM, windows: Windows) -> dict:
    """{ade_m, fde_m, count} of the model and {cv_ade_m, cv_fde_m} of constant velocity on the
    same windows."""
    cv = evaluate_cv_windows(windows, model.config)
    return {**evaluate_windows(model, windows, bucket=True), "cv_ade_m": cv["ade_m"],
            "cv_fde_m": cv["fde_m"]}


def format_scores(scores: dict, label: str = "") -> str:
    """One line comparing the model with the constant-velocity baseline, e.g.
    "hotel: Social-LSTM ADE 0.52 m FDE 1.10 m | constant velocity ADE 0.35 m FDE 0.60 m
    (1,234 windows)"."""
    head = f"{label}: " if label else ""
    return (f"{head}Social-LSTM ADE {scores['ade_m']:.2f} m FDE {scores['fde_m']:.2f} m | "
            f"constant velocity ADE {scores['cv_ade_m']:.2f} m FDE {scores['cv_fde_m']:.2f} m "
            f"({scores['count']:,} windows)")
