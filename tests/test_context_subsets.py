"""Context subsets (metrics.study.context_subsets) on real SUMO shards: each label's rule re-checked
with an independent reading of the shard (OpenCV's point-polygon distance, the raw signal table),
and the labels spread over an evaluate-style result."""

import cv2
import numpy as np
import pytest

from metrics.study.context_subsets import SUBSETS, SubsetRules, label_result, label_samples
from tests.eval_results import eval_result, modal_scores
from predictor.raster.palette import signal_class
from sim.dataset import Shard, list_shards
from sim.types import ActorType, wrap_angle

pytestmark = pytest.mark.sumo


def _samples(shard):
    s = shard.samples((ActorType.PEDESTRIAN, ActorType.BICYCLE), stride=2)
    return s, [ActorType(t).label for t in s["actor_type"]]


def _near_signalised_crosswalk(shard, xy, within_m):
    cw = shard.hdmap.polygons["crosswalk"]
    for p in np.flatnonzero(cw.link_index >= 0):
        contour = cw.polygon(int(p)).astype(np.float32).reshape(-1, 1, 2)
        if cv2.pointPolygonTest(contour, (float(xy[0]), float(xy[1])), True) >= -within_m - 1e-3:
            return True
    return False


def test_labels_follow_their_rules_on_real_shards(tiny_dataset):
    rules = SubsetRules()
    totals = dict.fromkeys(SUBSETS, 0)
    for path in list_shards(tiny_dataset):
        shard = Shard.open(path)
        s, types = _samples(shard)
        lab = label_samples(shard, s["frame"], s["actor_id"], types, rules)
        assert all(v.shape == (len(s),) and v.dtype == bool for v in lab.values())
        assert not (lab["rest"] & (lab["crossing_entry"] | lab["signal_change"]
                                   | lab["bicycle_turning"])).any()
        assert (lab["rest"] | lab["crossing_entry"] | lab["signal_change"]
                | lab["bicycle_turning"]).all()
        bike = np.array(types) == "bicycle"
        assert not (lab["bicycle_turning"] & ~bike).any()
        frames = shard.frames
        for i in np.flatnonzero(lab["crossing_entry"] | lab["bicycle_turning"]
                                | lab["signal_change"]):
            frame, aid = int(s["frame"][i]), s["actor_id"][i]
            gt = shard.ground_truth(frame)
            g = list(gt.actor_ids).index(aid)
            if lab["crossing_entry"][i]:
                assert gt.speed_mps[g] < rules.standing_mps
                if not bike[i]:  # pedestrians: only signalised crosswalks count
                    assert _near_signalised_crosswalk(shard, gt.xy_m[g], rules.near_m)
            if lab["bicycle_turning"][i]:
                xy, ok = shard.future(frame, [aid])
                path_xy = xy[0][ok[0]]
                d = path_xy[-1] - path_xy[-11]
                assert abs(float(wrap_angle(np.arctan2(d[1], d[0]) - gt.heading_rad[g]))) > np.radians(
                    rules.turn_deg)
            if lab["signal_change"][i]:  # some signal of the shard changes class within 3 s
                near = frames[(frames >= frame - 31) & (frames <= frame + 30)]
                states = [tuple(signal_class(shard.signals_at(int(f)).state).tolist())
                          for f in near]
                assert len(set(states)) > 1
        for k in SUBSETS:
            totals[k] += int(lab[k].sum())
    # two 40 s urban_grid shards hold samples of every subset
    assert all(totals[k] > 0 for k in SUBSETS), totals


def test_label_result_gives_every_predictor_row_of_a_sample_its_labels(tiny_dataset):
    path = list_shards(tiny_dataset)[0]
    shard = Shard.open(path)
    s, types = _samples(shard)
    s, types = s[:300], types[:300]
    n = len(s)
    err = np.arange(2 * n * 60, dtype=float).reshape(2 * n, 60)
    mins = err[:, 0] / 2
    res = eval_result(shard=[path.name] * (2 * n), scenario=["urban_grid"] * (2 * n),
                      frame=[int(f) for f in s["frame"]] * 2, actor_id=list(s["actor_id"]) * 2,
                      actor_type=types * 2, predictor=["a"] * n + ["b"] * n, err_m=err,
                      modal=modal_scores({"min_ade": (mins, mins > 10)}, 2 * n))
    rows = label_result(res, tiny_dataset)
    direct = label_samples(shard, s["frame"], s["actor_id"], types)
    for k in SUBSETS:
        np.testing.assert_array_equal(rows[k][:n], direct[k])
        np.testing.assert_array_equal(rows[k][n:], direct[k])
    sub = res.take(rows["rest"])  # every column and the modal scores follow the rows
    m = int(direct["rest"].sum())
    assert sub.num_rows == 2 * m and list(sub.predictor).count("a") == m
    np.testing.assert_array_equal(sub.err_m, res.err_m[rows["rest"]])
    np.testing.assert_array_equal(sub.sample_keys, res.sample_keys[rows["rest"]])
    v, ok = sub.modal.metrics["min_ade"]
    np.testing.assert_array_equal(v, mins[rows["rest"]])
    np.testing.assert_array_equal(ok, (mins > 10)[rows["rest"]])
    assert len(sub.modal.prob) == 2 * m and sub.shards == res.shards
