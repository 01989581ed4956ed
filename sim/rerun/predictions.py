"""Predictions of a recording and the truth they are scored against, in world metres, under
the names and in the colours the caller gives (nothing here knows of models):
world/predictions/{name} one 6 s strip per predicted VRU (a multimodal prediction one strip per
mode, opacity following the mode's probability, and .../spread its bands), world/future the
true future of the predicted VRUs."""

from __future__ import annotations

import numpy as np
import rerun as rr

from sim.rerun.recording import FUTURE_RGB, R_FUTURE, R_PRED, set_time
from sim.types import MultiModal

__all__ = ["log_predictions", "mode_alpha", "spread_bands", "log_modes", "log_future"]


def log_predictions(rec: rr.RecordingStream, t_s: float, predictor_name: str, actor_ids,
                    xy_m: np.ndarray, *, rgb: tuple[int, int, int],
                    start_xy_m: np.ndarray | None = None) -> None:
    """Log one predictor's trajectories to world/predictions/{predictor_name} in colour `rgb`
    (0..255): one strip per actor through its (H, 2) world points; `start_xy_m` (K, 2), when
    given, is prepended so the strip starts at the actor. Raises ValueError if xy_m is not
    (K, H, 2) for K ids."""
    ids = [str(a) for a in actor_ids]
    xy_m = np.asarray(xy_m, dtype=np.float64)
    if xy_m.ndim != 3 or xy_m.shape[0] != len(ids) or xy_m.shape[2] != 2:
        raise ValueError(f"log_predictions({predictor_name}): xy_m shape {xy_m.shape}, "
                         f"expected ({len(ids)}, H, 2)")
    set_time(rec, t_s)
    path = f"world/predictions/{rr.escape_entity_path_part(predictor_name)}"
    if not ids:
        rec.log(path, rr.Clear(recursive=False))
        return
    if start_xy_m is not None:
        xy_m = np.concatenate([np.asarray(start_xy_m, np.float64).reshape(-1, 1, 2), xy_m], axis=1)
    rec.log(path, rr.LineStrips2D(list(xy_m), colors=tuple(rgb), radii=R_PRED,
                                  labels=ids, show_labels=False, draw_order=30.0))


def mode_alpha(prob) -> np.ndarray:
    """Opacity (0..255 uint8) of modes of probability `prob`: 40 + 215 p, so a certain mode is
    opaque and an unlikely one faint but still visible; monotone in p."""
    p = np.clip(np.asarray(prob, dtype=np.float64), 0.0, 1.0)
    return np.round(40.0 + 215.0 * p).astype(np.uint8)


def spread_bands(xy_m: np.ndarray, spread_m: np.ndarray) -> np.ndarray:
    """(N, 2H + 1, 2) closed outlines of bands mean +- spread across each path: the left edge
    forward, the right edge back, closed. xy_m (N, H, 2) world metres, spread_m (N, H) metres.
    The across direction at a point is the normal of the path's local direction (central
    differences; (0, 1) where the path stands still)."""
    xy_m = np.asarray(xy_m, dtype=np.float64)
    spread_m = np.asarray(spread_m, dtype=np.float64)
    if xy_m.ndim != 3 or spread_m.shape != xy_m.shape[:2] or xy_m.shape[1] < 2:
        raise ValueError(f"spread_bands: xy_m {xy_m.shape} must be (N, H>=2, 2) and spread_m "
                         f"{spread_m.shape} (N, H)")
    d = np.gradient(xy_m, axis=1)  # (N, H, 2)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    normal = np.where(n > 1e-9, np.stack([-d[..., 1], d[..., 0]], -1) / np.maximum(n, 1e-9),
                      np.array([0.0, 1.0]))
    left = xy_m + normal * spread_m[..., None]
    right = xy_m - normal * spread_m[..., None]
    return np.concatenate([left, right[:, ::-1], left[:, :1]], axis=1)


def log_modes(rec: rr.RecordingStream, t_s: float, predictor_name: str, actor_ids,
              modes: MultiModal, *, rgb: tuple[int, int, int],
              start_xy_m: np.ndarray | None = None) -> None:
    """Log a multimodal prediction to world/predictions/{predictor_name}: one strip per (actor,
    mode) in colour `rgb` with opacity `mode_alpha(prob)`, labelled "id #m p=0.42"; with spreads,
    their bands (`spread_bands`, mean +- spread) to .../spread at a third of the mode's opacity
    (cleared when there are none). `start_xy_m` (K, 2) as in `log_predictions`. Raises
    ValueError if `modes` is malformed or not about len(actor_ids) actors."""
    ids = [str(a) for a in actor_ids]
    modes.validate()
    if modes.num != len(ids):
        raise ValueError(f"log_modes({predictor_name}): {modes.num} predictions for {len(ids)} ids")
    set_time(rec, t_s)
    path = f"world/predictions/{rr.escape_entity_path_part(predictor_name)}"
    k, m = modes.prob.shape
    if not ids:
        rec.log(path, rr.Clear(recursive=True))
        return
    xy = modes.xy_m.reshape(k * m, -1, 2)
    if start_xy_m is not None:
        start = np.repeat(np.asarray(start_xy_m, np.float64).reshape(-1, 2), m, axis=0)
        xy = np.concatenate([start[:, None], xy], axis=1)
    alpha = mode_alpha(modes.prob.reshape(-1))
    rgba = np.concatenate([np.tile(np.asarray(rgb, np.uint8), (k * m, 1)), alpha[:, None]], 1)
    labels = [f"{a} #{j} p={modes.prob[i, j]:.2f}" for i, a in enumerate(ids) for j in range(m)]
    rec.log(path, rr.LineStrips2D(list(xy), colors=rgba, radii=R_PRED, labels=labels,
                                  show_labels=False, draw_order=30.0))
    if modes.spread_m is None:
        rec.log(f"{path}/spread", rr.Clear(recursive=False))
        return
    bands = spread_bands(modes.xy_m.reshape(k * m, -1, 2), modes.spread_m.reshape(k * m, -1))
    band_rgba = rgba.copy()
    band_rgba[:, 3] = (alpha.astype(np.int64) // 3).astype(np.uint8)
    rec.log(f"{path}/spread", rr.LineStrips2D(list(bands), colors=band_rgba, radii=R_FUTURE,
                                              labels=labels, show_labels=False, draw_order=29.0))


def log_future(rec: rr.RecordingStream, t_s: float, actor_ids, xy_m: np.ndarray,
               valid: np.ndarray, *, path: str = "world/future") -> None:
    """Log the true future (K, H, 2) world metres, drawing only the `valid` (K, H) steps; actors
    with fewer than two valid steps are left out. Raises ValueError on mismatched shapes."""
    ids = [str(a) for a in actor_ids]
    xy_m, valid = np.asarray(xy_m, np.float64), np.asarray(valid, bool)
    if xy_m.shape[:1] != (len(ids),) or valid.shape != xy_m.shape[:2]:
        raise ValueError(f"log_future: xy_m {xy_m.shape} / valid {valid.shape} for {len(ids)} ids")
    set_time(rec, t_s)
    keep = [(a, xy_m[k, valid[k]]) for k, a in enumerate(ids) if valid[k].sum() >= 2]
    if not keep:
        rec.log(path, rr.Clear(recursive=False))
        return
    rec.log(path, rr.LineStrips2D([s for _, s in keep], colors=FUTURE_RGB, radii=R_FUTURE,
                                  labels=[a for a, _ in keep], show_labels=False, draw_order=31.0))
