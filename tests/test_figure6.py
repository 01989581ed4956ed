"""Figure 6 (`metrics.figure6.red_onset`, `metrics.figure6.run`): the red-onset case finder on a synthetic
lane and on a real 45 s SUMO shard, and the figure command writing its PNG, .rrd and report.

The SUMO shard is `urban_grid` seed 61 for 45 s: its first red onsets are at frame 360 (36 s),
with 6 s of ground truth after them. The models are tiny random FMNets (32 px; one with traffic
lights in its raster, one without), as in tests/test_by_type.py."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from metrics.figure6.red_onset import RED, approach_line, find_red_onset_cases, lane_position
from predictor.raster.palette import signal_class
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.types import ActorType

SEED, DURATION_S = 61, 45


def _synthetic_map() -> HDMap:
    """Lane a (0,0)->(100,0) then b (100,0)->(103,0), which ends at a stop line; lane c runs the
    other way 3 m beside them (never chained onto b: wrong direction)."""
    cl = Centerlines.from_list(["a", "b", "c"], [[(0, 0), (50, 0), (100, 0)], [(100, 0), (103, 0)],
                                                 [(103, 3), (0, 3)]])
    sl = StopLines.from_list([[(103, -1), (103, 1)]], ["T"], [0], ["lane"], ["b"])
    return HDMap({}, cl, sl)


def test_approach_line_chains_the_lanes_before_a_short_controlled_lane():
    hd = _synthetic_map()
    line = approach_line(hd, 1, 30.0)
    np.testing.assert_allclose(line, [(0, 0), (50, 0), (100, 0), (103, 0)])
    assert len(approach_line(hd, 1, 2.0)) == 2  # long enough already: lane b alone
    lat, dist, heading = lane_position(line, np.array([(50.0, 1.0), (102.0, -0.5), (105.0, 0.0)]))
    np.testing.assert_allclose(lat, [1.0, 0.5, 0.0])
    np.testing.assert_allclose(dist, [53.0, 1.0, -2.0])  # past the end: negative
    np.testing.assert_allclose(heading, 0.0)


def test_the_sentence_follows_the_interval():
    from metrics.figure6.scores import interval_sentence

    assert "lower for the full model" in interval_sentence("ADE", -0.3, -0.5, -0.1)
    assert "higher for the full model" in interval_sentence("ADE", 0.3, 0.1, 0.5)
    assert "No difference in ADE" in interval_sentence("ADE", 0.1, -0.1, 0.3)
    assert "No interval" in interval_sentence("ADE", -0.3, float("nan"), float("nan"))


def test_the_verdict_against_the_papers_figure6_follows_the_stopping_riders_interval():
    from metrics.figure6.scores import paper_verdict

    def summary(mean, lo, hi):
        return {"truth stops within 6 s": {"d_travel_m": (mean, lo, hi)}}

    assert "**agrees**" in paper_verdict(summary(-0.5, -0.9, -0.1))
    wrong = paper_verdict(summary(1.1, 0.4, 1.8))  # more motion with the light: the opposite
    assert "**disagrees**, the opposite" in wrong and "[+0.40, +1.80]" in wrong
    assert "**inconclusive**" in paper_verdict(summary(0.1, -0.2, 0.4))
    assert "no verdict" in paper_verdict(summary(0.1, float("nan"), float("nan")))


@pytest.fixture(scope="module")
def short_shard(tmp_path_factory):
    from sim.dataset import Shard

    out = tmp_path_factory.mktemp("fig6") / "data"
    r = subprocess.run([sys.executable, "-m", "sim.generate", "--no-progress", "--scenario",
                        "urban_grid", "--seeds", str(SEED), "--duration", str(DURATION_S),
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out, Shard.open(out / f"urban_grid_s{SEED:03d}")


def _class(shard, frame: int, tls: str, link: int) -> int:
    s = shard.signals_at(frame)
    hit = (s.tls_id == tls) & (s.link_index == link)
    assert hit.sum() == 1
    return int(signal_class(s.state[hit])[0])


@pytest.mark.sumo
@pytest.mark.slow
def test_cases_are_bicyclists_approaching_a_line_at_its_red_onset(short_shard):
    _, shard = short_shard
    cases = find_red_onset_cases(shard)
    cases.validate()
    assert cases.num >= 1
    samples = {(int(f), a) for f, a in shard.samples(actor_types=(ActorType.BICYCLE,))[
        ["frame", "actor_id"]].tolist()}
    lanes = list(shard.hdmap.centerlines.lane_ids)
    for k in range(cases.num):
        f, a, tls, link = int(cases.frame[k]), cases.actor_id[k], cases.tls_id[k], int(cases.link_index[k])
        assert _class(shard, f, tls, link) == RED and _class(shard, f - 1, tls, link) != RED
        assert (f, a) in samples  # scorable: 1 s tracked history, 6 s of truth
        gt = shard.ground_truth(f)
        i = list(gt.actor_ids).index(a)
        assert gt.actor_type[i] == ActorType.BICYCLE and gt.speed_mps[i] >= 1.0
        lane = lanes.index(cases.lane_id[k])
        assert shard.hdmap.centerlines.allows_bicycle[lane]
        lat, dist, hdg = lane_position(approach_line(shard.hdmap, lane, 50.0), gt.xy_m[i][None])
        assert lat[0] <= 2.0 and 0.5 < dist[0] <= 50.0
        assert dist[0] == pytest.approx(cases.distance_m[k])
        assert abs(np.angle(np.exp(1j * (gt.heading_rad[i] - hdg[0])))) <= np.pi / 4
    # the thresholds bite: a window shorter than the nearest case's distance drops it
    nearer = find_red_onset_cases(shard, max_distance_m=float(cases.distance_m.min()) - 0.01)
    assert nearer.num < cases.num
    assert find_red_onset_cases(shard, min_speed_mps=100.0).num == 0


@pytest.mark.sumo
@pytest.mark.slow
def test_the_counterfactual_input_shows_only_the_changed_links_green(short_shard):
    from metrics.figure6.scores import shown_green
    from predictor.raster import Rasterizer, get_preset, scaled

    _, shard = short_shard
    cases = find_red_onset_cases(shard)
    f, a, tls = int(cases.frame[0]), cases.actor_id[0], cases.tls_id[0]
    ctx, prev = shard.context(f), shard.signals_at(f - 1)
    green = shown_green(ctx, prev, tls)
    now, was, cf = ctx.signals.as_dict(), prev.as_dict(), green.signals.as_dict()
    changed = {k for k in now if cf[k] != now[k]}
    assert (tls, int(cases.link_index[0])) in changed
    assert all(k[0] == tls and now[k] == "r" and was[k] != "r" and cf[k] == "G" for k in changed)
    r = Rasterizer(shard.hdmap, scaled(get_preset("paper"), 64))
    assert not np.array_equal(r.render(ctx.tracks, ctx.signals, [a]).images,
                              r.render(green.tracks, green.signals, [a]).images)


def _write_run(run_dir, raster: str, *, seed: int):
    from predictor.data import STATE_DIM
    from predictor.models import build_model, save_checkpoint
    from predictor.raster import get_preset, num_channels, scaled

    torch.manual_seed(seed)
    rc = scaled(get_preset(raster), 32)
    model = build_model("fmnet", fusion="spatial", in_channels=num_channels(rc),
                        state_dim=STATE_DIM, input_size=32)
    run_dir.mkdir(parents=True)
    save_checkpoint(run_dir / "best.pt", model)
    (run_dir / "run.json").write_text(json.dumps({"config": {
        "raster": raster, "raster_size": 32, "actor_type": "bicycle", "iterations": 0}}))
    return run_dir


@pytest.mark.sumo
@pytest.mark.slow
def test_figure_command_writes_png_rrd_and_report(short_shard, tmp_path):
    from metrics.figure6.run import main
    from sim.rerun import read_recording

    data, shard = short_shard
    full = _write_run(tmp_path / "full", "paper", seed=1)
    no_tl = _write_run(tmp_path / "no_tl", "no_traffic_lights", seed=2)
    from metrics.figure6.run import Figure6Config

    # the command's approach window (50 m), not the finder's own default (30 m)
    n = find_red_onset_cases(shard, max_distance_m=Figure6Config.max_distance_m).num
    out = tmp_path / "out"
    out.mkdir()
    args = ["--data", str(data), "--full", str(full), "--no-tl", str(no_tl), "--before-s", "1",
            "--png", str(out / "f.png"), "--rrd", str(out / "f.rrd"), "--md", str(out / "f.md"),
            "--no-progress"]
    assert main(args) == 0
    img = cv2.imread(str(out / "f.png"))
    assert img is not None and img.ndim == 3 and min(img.shape[:2]) > 500
    md = (out / "f.md").read_text()
    assert f"| all | {n} (" in md, [ln for ln in md.splitlines() if ln.startswith("| all")]
    assert "95 %" in md and "metrics.figure6 --data" in md
    assert "Verdict (`metrics.figure6.scores.paper_verdict`): Against the paper's Figure 6" in md
    entities = set(read_recording(out / "f.rrd"))
    assert {"/world/predictions/fmnet_full", "/world/predictions/fmnet_no_tl",
            "/world/future", "/world/actors/gt"} <= entities
    assert sum(e.startswith("/rasters/") for e in entities) == 2  # both models' inputs
    first = ((out / "f.md").read_bytes(), (out / "f.png").read_bytes())
    assert main(args) == 0  # same inputs, same seed: the same report and figure bytes
    assert ((out / "f.md").read_bytes(), (out / "f.png").read_bytes()) == first


@pytest.mark.sumo
@pytest.mark.slow
def test_swapped_models_are_refused_before_writing(short_shard, tmp_path):
    data, _ = short_shard
    full = _write_run(tmp_path / "full", "paper", seed=1)
    no_tl = _write_run(tmp_path / "no_tl", "no_traffic_lights", seed=2)
    r = subprocess.run([sys.executable, "-m", "metrics.figure6", "--data", str(data), "--full",
                        str(no_tl), "--no-tl", str(full), "--png", str(tmp_path / "f.png"),
                        "--rrd", str(tmp_path / "f.rrd")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "--full" in r.stderr and "without traffic lights" in r.stderr
    assert not (tmp_path / "f.png").exists() and not (tmp_path / "f.rrd").exists()


def test_shipped_no_tl_model_is_the_bicycle_recipe_without_traffic_lights():
    """models/ablations/fmnet_bicycle_no_tl: loads, and its run.json differs from the shipped
    bicycle model's only in the raster preset and the output folder."""
    from pathlib import Path

    from predictor.fmnet_predictor import RasterNetPredictor

    models = Path(__file__).resolve().parent.parent / "models"
    p = RasterNetPredictor(models / "ablations" / "fmnet_bicycle_no_tl")
    assert p.actor_type == "bicycle" and p.raster_config.size_px == 64
    assert not p.raster_config.traffic_lights
    cfg = {k: json.loads((models / d / "run.json").read_text())["config"]
           for k, d in (("full", "fmnet_bicycle"), ("no_tl", "ablations/fmnet_bicycle_no_tl"))}
    differ = {k for k in cfg["full"] if cfg["full"][k] != cfg["no_tl"].get(k)}
    assert differ == {"raster", "out_dir"}, differ
    assert cfg["no_tl"]["raster"] == "no_traffic_lights"
