"""The real-world test map: the Bad Hersfeld town-centre crop (an OSM import by DLR, not made by
netgenerate) as HD map, shard and raster, with the oddities such nets have (scenarios/nets/)."""

import gzip
import json
import subprocess
import sys

import numpy as np
import pytest
import shapely

from sim.scenario.spec import SCENARIO_DIR, load_scenario

NET = SCENARIO_DIR / "nets" / "bad_hersfeld_centre.net.xml.gz"


def _gen(out, *, seed: int = 0, duration: float = 20):
    r = subprocess.run([sys.executable, "-m", "sim.generate", "--no-progress", "--scenario",
                        "bad_hersfeld", "--seeds", str(seed), "--duration", str(duration),
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out / f"bad_hersfeld_s{seed:03d}"


def test_the_crop_is_in_the_repo_with_its_licence_and_the_study_holds_it_out():
    from metrics.study.run import PRESETS

    s = load_scenario("bad_hersfeld")
    assert s.network.net_file == NET.resolve() and s.network.generator == ""
    assert NET.stat().st_size < 1_000_000
    folder = NET.parent
    assert "Eclipse Public License - v 2.0" in (folder / "LICENSE-EPL-2.0.txt").read_text()
    readme = (folder / "README.md").read_text()
    assert "629e34cb444db1c7c48c852760af7b4349248837" in readme and "ODbL" in readme
    assert "--keep-edges.in-boundary 6450,7330,7150,8120" in readme
    for preset in ("cpu", "paper"):
        held = PRESETS[preset].heldout_scenarios
        assert {"campus", "bad_hersfeld"} <= set(held), preset
        assert not set(held) & set(PRESETS[preset].scenarios)


@pytest.fixture(scope="module")
def hdmap():
    from sim.world.sumo_map import load_hdmap

    m = load_hdmap(NET)
    m.validate()
    return m


@pytest.mark.sumo
def test_the_crop_loads_with_crosswalks_sidewalks_and_signals(hdmap):
    assert hdmap.layer("crosswalk").num >= 200 and hdmap.layer("sidewalk").num >= 400
    assert hdmap.layer("walkingarea").num >= 400 and hdmap.layer("road").num >= 400
    signalised = hdmap.layer("crosswalk").tls_id != ""
    assert signalised.sum() >= 40 and (hdmap.layer("crosswalk").link_index[signalised] >= 0).all()
    assert len(set(hdmap.stop_lines.tls_id.tolist())) >= 12  # 12 TLS programs + 1 rail crossing
    assert set(hdmap.stop_lines.kind.tolist()) == {"lane", "crosswalk"}
    # no bike lanes in this OSM import: bicycles share the traffic lanes
    assert hdmap.layer("bike_lane").num == 0
    c = hdmap.centerlines
    assert (c.allows_bicycle & c.allows_vehicle).sum() >= 500


@pytest.mark.sumo
def test_oddity_rail_crossing_signal_with_unindexed_links(hdmap):
    """A rail level crossing is a signal without a tlLogic, and two of its links carry
    linkIndex=-1: no stop line may take state[-1]."""
    text = gzip.decompress(NET.read_bytes()).decode()
    assert 'type="rail_crossing"' in text and 'tl="1154380626" linkIndex="-1"' in text
    rail = hdmap.stop_lines.tls_id == "1154380626"
    assert rail.sum() >= 2 and (hdmap.stop_lines.link_index >= 0).all()


@pytest.mark.sumo
def test_oddity_self_intersecting_walkingarea_is_painted(hdmap):
    """OSM walking areas can be self-intersecting polygons (50 in the crop): the rasterizer still
    paints the area inside them."""
    from predictor import raster as R
    from sim.types import ActorType, SignalStates, Tracks

    wa = hdmap.layer("walkingarea")
    polys = [shapely.Polygon(wa.polygon(p)) for p in range(wa.num)]
    bad = [p for p, g in enumerate(polys) if not g.is_valid]
    assert len(bad) >= 10
    p = max(bad, key=lambda k: shapely.make_valid(polys[k]).area)
    others = shapely.union_all([shapely.make_valid(g) for k, g in enumerate(polys) if k != p])
    inside = shapely.make_valid(polys[p]).difference(others.buffer(0.5))
    point = np.array(inside.representative_point().coords[0])
    target = point + np.array([0.0, -8.0])  # 8 m south, heading north: the area is ahead
    n = 11
    xy = np.repeat(target[None, None], n, axis=0)
    tracks = Tracks(np.array(["t"], dtype=object), np.array([ActorType.PEDESTRIAN], np.int8),
                    np.array([0.5]), np.array([0.5]), np.arange(n) * 0.1, np.ones((n, 1), bool),
                    xy, np.zeros((n, 1, 2)), np.zeros((n, 1, 2)), np.full((n, 1), np.pi / 2),
                    np.zeros((n, 1)))
    batch = R.rasterize(hdmap, tracks, SignalStates.empty(), ["t"], R.LEARNED_COLORS)
    channel = R.channel_names(R.LEARNED_COLORS).index("walkingarea")
    col, row = np.rint(R.world_to_raster(point[None], batch.raster_from_world[0])[0]).astype(int)
    assert batch.images[0, channel, row - 1:row + 2, col - 1:col + 2].min() == 255


@pytest.fixture(scope="module")
def shard(tmp_path_factory):
    return _gen(tmp_path_factory.mktemp("bh"))


@pytest.mark.sumo
@pytest.mark.slow
def test_a_20_s_shard_has_pedestrian_and_bicycle_samples_and_every_signal(shard):
    from sim.dataset import Shard
    from sim.types import ActorType

    meta = json.loads((shard / "meta.json").read_text())
    assert meta["scenario"] == "bad_hersfeld" and meta["ticks"] == 200
    s = Shard.open(shard)
    kinds = s.samples(actor_types=(ActorType.PEDESTRIAN, ActorType.BICYCLE))["actor_type"]
    assert (kinds == ActorType.PEDESTRIAN).sum() > 100 and (kinds == ActorType.BICYCLE).sum() > 100
    # every stop line and signalised crosswalk of the map reads a link SUMO reports
    frame = int(s.frames[len(s.frames) // 2])
    sig = s.signals_at(frame)
    have = set(zip(sig.tls_id.tolist(), sig.link_index.tolist()))
    lines = s.hdmap.stop_lines
    assert set(zip(lines.tls_id.tolist(), lines.link_index.tolist())) <= have


@pytest.mark.sumo
@pytest.mark.slow
def test_a_vru_raster_there_is_not_empty(shard):
    from predictor import raster as R
    from sim.dataset import Shard
    from sim.types import ActorType

    s = Shard.open(shard)
    index = s.samples(actor_types=(ActorType.PEDESTRIAN, ActorType.BICYCLE))
    frame, actor = int(index["frame"][len(index) // 2]), str(index["actor_id"][len(index) // 2])
    ctx = s.context(frame)
    img = R.rasterize(s.hdmap, ctx.tracks, ctx.signals, [actor], R.PAPER).images[0]
    assert tuple(img[:, 249, 150]) == R.TARGET_RGB  # the target's box at its place (PAPER)
    assert (img.max(0) > 0).mean() > 0.05  # and the map around it: roads, sidewalks, lanes


@pytest.mark.sumo
@pytest.mark.slow
def test_same_seed_same_bytes(shard, tmp_path):
    again = _gen(tmp_path)
    files = json.loads((shard / "meta.json").read_text())["files"]
    assert files == json.loads((again / "meta.json").read_text())["files"]
    assert set(files) >= {"tracks.parquet", "signals.parquet", "map.parquet"}


@pytest.mark.sumo
@pytest.mark.slow
def test_context_subsets_label_the_imported_map_with_its_oddities(shard):
    """Crosswalks of one joined signal share a link index there, and some junction shapes are
    invalid polygons: the study's context subsets (metrics.study.context_subsets) still label every
    sample, one signal column per crosswalk."""
    from metrics.study.context_subsets import SUBSETS, label_samples
    from metrics.figure6.red_onset import signal_series
    from sim.dataset import Shard
    from sim.types import ActorType

    s = Shard.open(shard)
    cw = s.hdmap.polygons["crosswalk"]
    keys = [(t, int(i)) for t, i in zip(cw.tls_id, cw.link_index) if i >= 0]
    assert len(set(keys)) < len(keys)  # the oddity is there
    series = signal_series(s, keys)
    assert series.shape == (len(s.frames), len(keys))
    first = {k: j for j, k in reversed(list(enumerate(keys)))}
    assert all((series[:, j] == series[:, first[k]]).all() for j, k in enumerate(keys))
    jn = s.hdmap.polygons["junction"]
    assert not all(shapely.Polygon(jn.polygon(p)).is_valid for p in range(jn.num))
    samples = s.samples((ActorType.PEDESTRIAN, ActorType.BICYCLE), stride=5)
    lab = label_samples(s, samples["frame"], samples["actor_id"],
                        [ActorType(t).label for t in samples["actor_type"]])
    assert set(lab) == set(SUBSETS) and all(v.shape == (len(samples),) for v in lab.values())
    assert not (lab["rest"] & lab["signal_change"]).any()
