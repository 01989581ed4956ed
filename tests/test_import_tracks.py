"""sim.import_tracks / sim.dataset.recorded: small ETH/UCY and Stanford Drone files written here
become ordinary shards (10 Hz ground truth on the recorded path, tracker columns, empty map) that
metrics.evaluate, metrics.realism and metrics.replay read; bad input fails with one line."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim import import_tracks
from sim.dataset import open_shard
from sim.dataset.recorded import read_eth_ucy, read_stanford_drone, resample
from sim.types import ActorType

ROOT = Path(__file__).resolve().parent.parent


def _eth_file(path: Path) -> Path:
    """Agent 1 walks east at 1 m/s for 24 s (frames step 10 = 0.4 s); agent 2 walks north at
    0.5 m/s with a 2.4 s gap after 8 s; agent 3 curves; tab and space separated, one comment."""
    rows = ["# frame agent x y"]
    for k in range(61):
        rows.append(f"{100 + 10 * k}\t1\t{0.4 * k:.3f}\t5.0")
    for k in [*range(21), *range(26, 61)]:
        rows.append(f"{100 + 10 * k} 2 -3.0 {0.2 * k:.3f}")
    for k in range(61):
        a = 0.05 * k
        rows.append(f"{100 + 10 * k}.0 3 {10 * np.cos(a):.4f} {10 * np.sin(a):.4f}")
    path.write_text("\n".join([rows[0], *sorted(rows[1:], key=lambda r: float(r.split()[0]))]) + "\n")
    return path


def _sdd_file(path: Path) -> Path:
    """A pedestrian (rows 0-599, lost in frames 300-329), a biker, a skater: 30 fps, pixels."""
    rows = []
    for track, label, px_per_frame in ((0, "Pedestrian", 0.8), (1, "Biker", 2.4), (2, "Skater", 1.5)):
        for f in range(600):
            cx, cy = 100 + px_per_frame * f, 400 - 50 * track
            lost = int(track == 0 and 300 <= f < 330)
            rows.append(f"{track} {cx - 4:.1f} {cy - 6:.1f} {cx + 4:.1f} {cy + 6:.1f} {f} {lost} 0 "
                        f'0 "{label}"')
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")
    return path


def test_eth_ucy_is_read_and_resampled_on_the_recorded_path(tmp_path):
    rec = read_eth_ucy(_eth_file(tmp_path / "eth.txt"))
    assert rec.step_s == 0.4 and len(rec.t_s) == 61 + 56 + 61 and rec.t_s.min() == 0.0
    data = resample(rec)
    one = data.actor_ids == "ped_1"
    assert one.sum() == 241  # 24 s at 10 Hz, both ends included
    np.testing.assert_allclose(data.xy_m[one, 0], 0.1 * data.frame[one], atol=1e-9)
    np.testing.assert_allclose(data.speed_mps[one], 1.0, atol=1e-9)
    two = data.frame[data.actor_ids == "ped_2"]
    assert np.diff(two).max() == 24  # the gap (last row at 8.0 s, next at 10.4 s) is not bridged
    assert set(data.actor_type.tolist()) == {int(ActorType.PEDESTRIAN)}


def test_stanford_drone_scale_flip_labels_and_lost_rows(tmp_path):
    rec = read_stanford_drone(_sdd_file(tmp_path / "a" / "annotations.txt"), 0.05)
    assert rec.dropped == {"lost": 30, "label Skater": 600}
    data = resample(rec)
    bike = data.actor_ids == "biker_1"
    assert set(data.actor_type[bike].tolist()) == {int(ActorType.BICYCLE)}
    # 2.4 px a frame x 30 fps x 0.05 m/px = 3.6 m/s east; image y 350 px -> world y = -17.5 m
    np.testing.assert_allclose(data.speed_mps[bike], 3.6, atol=1e-9)
    np.testing.assert_allclose(data.xy_m[bike, 1], -17.5)
    np.testing.assert_allclose(data.heading_rad[bike], 0.0, atol=1e-12)
    ped = data.frame[data.actor_ids == "pedestrian_0"]
    assert np.diff(ped).max() > 1  # cut at the lost frames


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.slow
def test_both_formats_become_shards_the_metrics_read(tmp_path, one_torch_thread):
    eth, sdd = _eth_file(tmp_path / "eth.txt"), _sdd_file(tmp_path / "deathCircle" / "video1" / "annotations.txt")
    data = tmp_path / "data"
    assert import_tracks.main(["--format", "eth_ucy", str(eth), "--out", str(data)]) == 0
    assert import_tracks.main(["--format", "stanford_drone", str(sdd), "--metres-per-pixel",
                               "0.05", "--out", str(data)]) == 0
    shard = open_shard(data, "eth_s000")
    m = shard.hdmap
    assert m.centerlines.num == m.stop_lines.num == 0 and all(p.num == 0 for p in m.polygons.values())
    assert shard.meta["backend"] == "recorded" and shard.meta["source"]["format"] == "eth_ucy"
    gt = shard.ground_truth(50)
    assert gt.num == 3 and abs(gt.xy_m[list(gt.actor_ids).index("ped_1"), 0] - 5.0) < 1e-9
    assert len(shard.samples()) > 0  # the tracker made valid tracks with 6 s futures
    sdd_shard = open_shard(data, "deathCircle_video1_s000")
    assert sdd_shard.meta["source"]["dropped"] == {"label Skater": 600, "lost": 30}
    before = (data / "eth_s000" / "tracks.parquet").read_bytes()
    r = _run("-m", "sim.import_tracks", "--format", "eth_ucy", eth, "--out", data)
    assert r.returncode == 0 and "already present" in r.stdout
    assert (data / "eth_s000" / "tracks.parquet").read_bytes() == before
    again = tmp_path / "again"
    assert import_tracks.main(["--format", "eth_ucy", str(eth), "--out", str(again)]) == 0
    assert (again / "eth_s000" / "tracks.parquet").read_bytes() == before  # same seed, same bytes

    ev = _run("-m", "metrics.evaluate", "--data", data, "--split", "all", "--predictors", "cv",
              "ukf", "fmnet=models/fmnet_pedestrian", "--out", tmp_path / "eval", "--no-progress")
    assert ev.returncode == 0, ev.stderr
    assert "| pedestrian | fmnet |" in (tmp_path / "eval" / "results.md").read_text()
    re_ = _run("-m", "metrics.realism", "--data", data, "--out", tmp_path / "realism",
               "--no-progress")
    assert re_.returncode == 0, re_.stderr
    rows = json.loads((tmp_path / "realism" / "results.json").read_text())["rows"]
    assert {(r["actor_type"], r["data"]) for r in rows} >= {("pedestrian", "eth"),
                                                             ("bicycle", "deathCircle_video1")}
    rp = _run("-m", "metrics.replay", "--data", data, "--shard", "eth_s000", "--rrd",
              tmp_path / "eth.rrd", "--frames", "100", "--no-progress")
    assert rp.returncode == 0, rp.stderr
    assert (tmp_path / "eth.rrd").stat().st_size > 1000


@pytest.mark.parametrize("args, words", [
    (["--format", "stanford_drone", "{sdd}"], "--metres-per-pixel is required"),
    (["--format", "eth_ucy", "{bad}"], "bad.txt:2: fields `frame agent x y` must be numbers"),
    (["--format", "eth_ucy", "{short}"], "short.txt:1: expected 4 fields"),
    (["--format", "eth_ucy", "{missing}"], "missing.txt: file not found"),
    (["--format", "eth_ucy", "{eth}", "{eth}"], "two input files give the name eth"),
])
def test_bad_input_is_one_line(tmp_path, args, words):
    files = {"sdd": _sdd_file(tmp_path / "s" / "annotations.txt"),
             "eth": _eth_file(tmp_path / "eth.txt"), "missing": tmp_path / "missing.txt"}
    files["bad"] = tmp_path / "bad.txt"
    files["bad"].write_text("10 1 0.0 0.0\n20 1 x 0.4\n")
    files["short"] = tmp_path / "short.txt"
    files["short"].write_text("10 1 0.0\n")
    argv = [a.format(**files) for a in args] + ["--out", str(tmp_path / "out")]
    r = _run("-m", "sim.import_tracks", *argv, timeout=120)
    assert r.returncode == 2 and words in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_shard_from_another_file_is_not_replaced_without_overwrite(tmp_path):
    eth = _eth_file(tmp_path / "eth.txt")
    out = tmp_path / "out"
    assert import_tracks.main(["--format", "eth_ucy", str(eth), "--out", str(out)]) == 0
    eth.write_text(eth.read_text().replace("\t5.0\n", "\t6.0\n"))
    assert import_tracks.main(["--format", "eth_ucy", str(eth), "--out", str(out)]) == 2
    assert open_shard(out, "eth_s000").ground_truth(0).xy_m[:, 1].max() < 5.5  # the old one
    assert import_tracks.main(["--format", "eth_ucy", str(eth), "--out", str(out),
                               "--overwrite"]) == 0
    assert open_shard(out, "eth_s000").ground_truth(0).xy_m[:, 1].max() == pytest.approx(6.0)
