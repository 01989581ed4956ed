"""metrics.tracker_consistency: chi-square bands, the verdict, the velocity NEES, the CLI."""

import json

import cv2
import numpy as np
import pytest

from metrics import tracker_consistency as tc
from sim.types import ActorType


def _samples(scale: dict, n_tracks=100, ticks=50, seed=0):
    """Chi-square draws with the right dof, multiplied per type by scale[type]."""
    rng = np.random.default_rng(seed)
    vals, typs, trks = {}, {}, {}
    for key, dof, _ in tc._METRICS:
        v, t, k = [], [], []
        for j, (atype, s) in enumerate(scale.items()):
            v.append(s * rng.chisquare(dof, n_tracks * ticks))
            t.append(np.full(n_tracks * ticks, atype, np.int8))
            k.append(j * n_tracks + np.repeat(np.arange(n_tracks), ticks))
        vals[key], typs[key], trks[key] = map(np.concatenate, (v, t, k))
    return tc.Samples(vals, typs, trks)


def test_consistent_draws_pass_and_scaled_ones_fail():
    rows = tc.summarize(_samples({ActorType.PEDESTRIAN: 1.0, ActorType.BICYCLE: 2.0,
                                  ActorType.VEHICLE: 0.5}))
    by = {r["actor_type"]: r for r in rows}
    assert by["pedestrian"]["consistent"] and by["pedestrian"]["nis_in_band"]
    assert abs(by["pedestrian"]["nees_pos_mean"] - 2.0) < 0.1
    assert abs(by["pedestrian"]["nis_above"] - 0.025) < 0.01
    assert not by["bicycle"]["consistent"] and not by["bicycle"]["nees_pos_in_band"]
    assert not by["vehicle"]["consistent"] and by["vehicle"]["nees_vel_mean"] < by["vehicle"]["nees_vel_lo"]
    # the band is for the number of tracks, not of ticks: 100 tracks x 2 dof
    from scipy.stats import chi2
    assert by["pedestrian"]["nees_pos_lo"] == pytest.approx(chi2.ppf(0.025, 200) / 100)
    table = tc.markdown_table(rows)
    assert "| pedestrian |" in table and "✗" in table and table.count("\n") == 5


def test_velocity_nees_in_the_filters_polar_coordinates():
    x = np.zeros((2, 6))
    x[:, 2], x[:, 3] = [0.1, np.pi - 0.05], [1.5, 2.0]
    p = np.tile(np.eye(6), (2, 1, 1))
    p[:, 2, 2], p[:, 3, 3] = 0.1 ** 2, 0.2 ** 2
    got = tc._vel_nees(x, p, np.array([0.0, -np.pi + 0.05]), np.array([1.3, 2.0]))
    np.testing.assert_allclose(got, [(0.1 / 0.1) ** 2 + (0.2 / 0.2) ** 2, (0.1 / 0.1) ** 2])


def test_bad_override_and_missing_data_exit_2(tmp_path, capsys):
    assert tc.main(["--data", str(tmp_path / "nope"), "--no-progress"]) == 2
    assert "--data" in capsys.readouterr().err
    assert tc.main(["--data", str(tmp_path), "--set", "ped_jerk_std_mps3", "--no-progress"]) == 2
    assert "FIELD=VALUE" in capsys.readouterr().err
    assert tc.main(["--data", str(tmp_path), "--set", "ped_jerk=1", "--no-progress"]) == 2
    assert "ped_jerk" in capsys.readouterr().err


def test_the_check_runs_the_tracker_settings_the_shards_were_made_with(tmp_path):
    import dataclasses

    from sim.tracking.config import TRACKER_DEFAULT

    own = dataclasses.replace(TRACKER_DEFAULT, ped_jerk_std_mps3=0.5)
    ids = {"scenario": "x", "seed": 0}
    for name, cfg in (("a", own), ("b", own), ("c", TRACKER_DEFAULT)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "meta.json").write_text(json.dumps({**ids,
                                                               "tracker": dataclasses.asdict(cfg)}))
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "meta.json").write_text(json.dumps(ids))
    assert tc.shards_tracker_config([tmp_path / "a", tmp_path / "b"], TRACKER_DEFAULT) == own
    assert tc.shards_tracker_config([tmp_path / "d"], TRACKER_DEFAULT) == TRACKER_DEFAULT
    with pytest.raises(ValueError, match="shards a and c were tracked with different settings"):
        tc.shards_tracker_config([tmp_path / "a", tmp_path / "c"], TRACKER_DEFAULT)
    for name, text, why in (("e", "[1, 2]", "field 'scenario' missing"),
                            ("f", json.dumps({**ids, "tracker": {"no_such_field": 1}}), "tracker"),
                            ("g", json.dumps({**ids, "tracker": [1]}), "tracker: must be")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "meta.json").write_text(text)
        with pytest.raises(ValueError, match=f"{name}/meta.json: {why}"):
            tc.shards_tracker_config([tmp_path / name], TRACKER_DEFAULT)


@pytest.mark.sumo
def test_default_tracker_is_consistent_on_a_sumo_shard(tiny_dataset, tmp_path):
    """The shards' own tracker settings (urban_grid's [tracker], tuned for the motion layer's
    walkers) pass for pedestrians and bicycles on real SUMO tracks, and the code's defaults (tuned
    for SUMO's own walkers: too little pedestrian process noise for the layer's) fail: the check
    can tell a mistuned filter."""
    out = tmp_path / "tc.json"
    assert tc.main(["--data", str(tiny_dataset), "--json", str(out), "--png",
                    str(tmp_path / "tc.png"), "--no-progress"]) == 0
    report = json.loads(out.read_text())
    rows = {r["actor_type"]: r for r in report["rows"]}
    assert report["config"]["ped_jerk_std_mps3"] == 0.5  # the scenario's, not the code's 0.2
    assert rows["pedestrian"]["nees_pos_n"] > 5000
    png = cv2.imread(str(tmp_path / "tc.png"))
    assert png is not None and png.ndim == 3 and min(png.shape[:2]) > 100 and png.std() > 0
    for t in ("pedestrian", "bicycle"):
        assert rows[t]["consistent"], rows[t]
    old = ["--set", "ped_jerk_std_mps3=0.2", "--set", "ped_yaw_accel_std_rps2=0.12"]
    assert tc.main(["--data", str(tiny_dataset), "--json", str(out), "--no-progress", *old]) == 0
    rows = {r["actor_type"]: r for r in json.loads(out.read_text())["rows"]}
    assert not rows["pedestrian"]["nees_vel_in_band"]
