"""The `cpu` study preset's small rasters on a real SUMO shard: traffic-light markers and
crosswalks >= 4 px across, a pedestrian's box >= 2 px (docs/raster.md, "Small rasters")."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from predictor.raster import Rasterizer, channel_names, training_config

SIZE, MIN_BOX_PX, MIN_TL_PX = 64, 2.0, 4.0  # metrics.study.run PRESETS["cpu"]


def _parts(mask: np.ndarray) -> list[np.ndarray]:
    """Pixel coordinates (K, 2) of each 8-connected part of `mask` not touching the border."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    out = []
    for k in range(1, n):
        ys, xs = np.nonzero(lab == k)
        if ys.min() > 0 and xs.min() > 0 and ys.max() < mask.shape[0] - 1 and xs.max() < mask.shape[1] - 1:
            out.append(np.stack([xs, ys], 1))
    return out


def across_px(pts: np.ndarray) -> float:
    """Narrow side of the smallest rotated rectangle holding the pixels, in pixels."""
    (_, _), (w, h), _ = cv2.minAreaRect((pts.astype(np.float32)))
    return min(w, h) + 1.0


def box_px(pts: np.ndarray) -> float:
    """Narrow side of the pixels' axis-aligned bounding box (a disc's diameter), in pixels."""
    return float(min(np.ptp(pts[:, 0]), np.ptp(pts[:, 1])) + 1)


def _crosswalks_px(r: Rasterizer, mat: np.ndarray, n: int) -> list[float]:
    """Each crosswalk drawn alone with the raster's transform as the rasterizer draws it
    (fixed-point fillPoly): its narrow side in px, for those wholly inside the raster."""
    from predictor.raster.transforms import FIXED_ONE, SHIFT, apply_fixed

    out = []
    for poly in r.static.crosswalks[0]:
        mask = np.zeros((n, n), np.uint8)
        cv2.fillPoly(mask, [apply_fixed(poly, mat[:2] * FIXED_ONE)], 1, cv2.LINE_8, SHIFT)
        parts = _parts(mask)
        if len(parts) == 1 and mask.sum() == len(parts[0]):
            out.append(across_px(parts[0]))
    return out


def extents(shard, preset: str, min_box_px: float = MIN_BOX_PX,
            min_tl_px: float = MIN_TL_PX) -> dict:
    """Smallest traffic-light marker / crosswalk / target pedestrian (its box at the current
    tick) drawn in the rasters of every pedestrian of the six busiest sampled frames, in px."""
    from sim.types import ActorType

    cfg = training_config(preset, SIZE, min_box_px=min_box_px, min_tl_px=min_tl_px)
    cfg = dataclasses.replace(cfg, learned_colors=True)  # same geometry, one channel per layer
    names = channel_names(cfg)
    r = Rasterizer(shard.hdmap, cfg)
    s = shard.samples(actor_types=(ActorType.PEDESTRIAN,), stride=10)
    frames, counts = np.unique(s["frame"], return_counts=True)
    found = {"tl": [], "crosswalk": [], "pedestrian": []}
    for f in frames[np.argsort(-counts)[:6]]:
        ctx = shard.context(int(f))
        batch = r.render(ctx.tracks, ctx.signals, list(s["actor_id"][s["frame"] == f]))
        for img, mat in zip(batch.images, batch.raster_from_world):
            tl = np.zeros(img.shape[1:], bool)
            for c in ("tl_red", "tl_yellow", "tl_green"):
                tl |= img[names.index(c)] > 0
            found["tl"] += [box_px(p) for p in _parts(tl)]
            found["crosswalk"] += _crosswalks_px(r, mat, SIZE)
            now = np.stack(np.nonzero(img[names.index("target")] == 255)[::-1], 1)
            found["pedestrian"].append(across_px(now))
    return {k: (min(v) if v else None, len(v)) for k, v in found.items()}


@pytest.mark.sumo
@pytest.mark.parametrize("preset", ["paper", "res_0_1", "res_0_3", "no_rotation"])
def test_cpu_preset_rasters_draw_markers_crosswalks_and_pedestrians_big_enough(tiny_dataset,
                                                                                preset):
    from sim.dataset import Shard, list_shards

    got = extents(Shard.open(list_shards(tiny_dataset)[0]), preset)
    (tl, n_tl), (cw, n_cw), (ped, _) = got["tl"], got["crosswalk"], got["pedestrian"]
    assert n_tl > 0 and tl >= 4, got
    assert ped >= 2, got
    if n_cw:  # a 30 m view may hold no whole crosswalk
        # 90 m on 64 px = 1.41 m/px: a 4 m crosswalk is 2.8 px (relaxed, docs/raster.md)
        assert cw >= (2 if preset == "res_0_3" else 4), got
    # without the minimum drawn sizes the 60 m view draws them smaller: the minimums matter
    if preset == "paper":
        bare = extents(Shard.open(list_shards(tiny_dataset)[0]), preset, 0.0, 0.0)
        assert bare["tl"][0] < 4 and bare["pedestrian"][0] < 2, bare
