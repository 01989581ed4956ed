"""Masked displacement metrics, the clustered bootstrap and the table rows on hand-computed cases."""

import numpy as np
import pytest

from metrics.scoring.displacement import (ade, ade_from_errors, cluster_bootstrap_ci, de_at,
                                  de_at_from_errors, displacement, fde, fde_from_errors,
                                  step_index, summary_rows, table_metrics)


def _case():
    """K=2, H=3. Sample 0: errors 3-4-5 triangles -> 5, 0, 10; sample 1: errors 1, 2, nan-masked."""
    gt = np.zeros((2, 3, 2))
    pred = np.zeros((2, 3, 2))
    pred[0, 0] = (3.0, 4.0)
    pred[0, 2] = (6.0, 8.0)
    pred[1, 0] = (1.0, 0.0)
    pred[1, 1] = (0.0, 2.0)
    gt[1, 2] = np.nan  # missing ground truth must not leak
    valid = np.array([[True, True, True], [True, True, False]])
    return pred, gt, valid


def test_displacement_per_step_with_mask():
    err, v = displacement(*_case())
    np.testing.assert_allclose(err, [[5.0, 0.0, 10.0], [1.0, 2.0, 0.0]])
    np.testing.assert_array_equal(v, [[True, True, True], [True, True, False]])


def test_ade_fde_count_only_complete_samples():
    a, va = ade(*_case())
    f, vf = fde(*_case())
    np.testing.assert_allclose(a, [5.0, 0.0])
    np.testing.assert_allclose(f, [10.0, 0.0])
    np.testing.assert_array_equal(va, [True, False])
    np.testing.assert_array_equal(vf, [True, False])


def test_de_at_uses_step_mask():
    pred, gt, valid = _case()
    e, v = de_at(pred, gt, valid, 0.2, dt_s=0.1)
    np.testing.assert_allclose(e, [0.0, 2.0])
    np.testing.assert_array_equal(v, [True, True])
    e, v = de_at(pred, gt, valid, 0.3, dt_s=0.1)
    np.testing.assert_array_equal(v, [True, False])


def test_step_index_paper_times():
    assert step_index(1.0, 60) == 9
    assert step_index(5.0, 60) == 49
    assert step_index(6.0, 60) == 59
    for bad in (0.0, 6.1, 0.15):
        with pytest.raises(ValueError):
            step_index(bad, 60)


def test_shape_errors():
    with pytest.raises(ValueError):
        displacement(np.zeros((2, 3, 2)), np.zeros((2, 4, 2)), np.ones((2, 3), bool))
    with pytest.raises(ValueError):
        ade(np.zeros((2, 3, 2)), np.zeros((2, 3, 2)), np.ones((2, 2), bool))


def test_error_level_metrics_are_the_trajectory_metrics():
    """ade/fde/de_at of trajectories == the *_from_errors reductions the tables use."""
    err, v = displacement(*_case())
    for a, b in ((ade(*_case()), ade_from_errors(err, v)), (fde(*_case()), fde_from_errors(err, v)),
                 (de_at(*_case(), 0.2, dt_s=0.1), de_at_from_errors(err, v, 0.2, dt_s=0.1))):
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    nan_masked = np.where(v, err, np.nan)  # a NaN under the mask never leaks into a value
    np.testing.assert_array_equal(ade_from_errors(nan_masked, v)[0], [5.0, 0.0])
    assert ade_from_errors(err.astype(np.float32), v)[0].dtype == np.float32
    with pytest.raises(ValueError):
        ade_from_errors(err, v[:, :2])


def _errors(step_errors, horizon=60):
    """(K, 60) errors: row k is 1 m at every step except step_errors[k] = {step: value}."""
    err = np.ones((len(step_errors), horizon))
    for k, steps in enumerate(step_errors):
        for i, x in steps.items():
            err[k, i] = x
    return err


def test_table_metrics_columns_and_step_indices():
    err = _errors([{9: 3.0, 49: 5.0, 59: 61.0}])
    valid = np.ones_like(err, bool)
    cols = table_metrics(err, valid)
    assert list(cols) == ["ade", "de1", "de5", "fde6"]
    assert cols["ade"][0][0] == pytest.approx((57 + 3 + 5 + 61) / 60)
    assert (cols["de1"][0][0], cols["de5"][0][0], cols["fde6"][0][0]) == (3.0, 5.0, 61.0)
    valid[0, 30] = False  # incomplete: sequence metrics drop it, per-step ones keep it at 1 s / 5 s
    cols = table_metrics(err, valid)
    assert [bool(cols[k][1][0]) for k in cols] == [False, True, True, False]


def test_cluster_bootstrap_resamples_actors_not_samples():
    """Two actors seen 50 times each: resampling actors drives the interval; one label per
    sample is the plain bootstrap, much narrower."""
    values = np.array([1.0] * 50 + [3.0] * 50)
    lo, hi = cluster_bootstrap_ci(values, np.array(["a"] * 50 + ["b"] * 50), seed=0)
    plo, phi = cluster_bootstrap_ci(values, np.arange(100), seed=0)
    assert lo == pytest.approx(1.0) and hi == pytest.approx(3.0)
    assert plo < 2.0 < phi and hi - lo > 3 * (phi - plo)
    x = np.random.default_rng(0).normal(2.0, 1.0, size=400)
    ci = cluster_bootstrap_ci(x, np.arange(400), seed=3)
    assert ci[0] < x.mean() < ci[1] and 0.1 < ci[1] - ci[0] < 0.3  # ~ 2 * 1.96 / sqrt(400)
    assert cluster_bootstrap_ci(x, np.arange(400), seed=3) == ci  # seeded
    assert cluster_bootstrap_ci(x, np.arange(400), seed=4) != ci
    assert all(np.isnan(cluster_bootstrap_ci([], [], seed=0)))


def test_summary_rows_order_counts_and_groups():
    err = _errors([{}, {}, {59: 3.0}, {}, {}])
    err[3] = 7.0
    valid = np.ones_like(err, bool)
    valid[4, 59] = False  # incomplete: not counted anywhere in the table
    kw = dict(actor_type=["bicycle", "pedestrian", "pedestrian", "pedestrian", "pedestrian"],
              predictor=["b", "b", "a", "b", "b"], cluster=["x", "y", "y", "z", "z"])
    rows = summary_rows(err, valid, seed=0, **kw)
    assert [(r["actor_type"], r["predictor"], r["n"]) for r in rows] == [
        ("pedestrian", "b", 2), ("pedestrian", "a", 1), ("bicycle", "b", 1)]
    ped_b = rows[0]
    assert ped_b["ade"] == pytest.approx(4.0) and ped_b["de1"] == pytest.approx(4.0)
    assert ped_b["ade_lo"] == pytest.approx(1.0) and ped_b["ade_hi"] == pytest.approx(7.0)
    assert rows[1]["fde6"] == 3.0 and rows[1]["ade"] == pytest.approx(62 / 60)
    grouped = summary_rows(err, valid, seed=0, group=("scenario", ["s", "t", "s", "t", "t"]), **kw)
    assert [(r["actor_type"], r["scenario"], r["predictor"], r["n"]) for r in grouped] == [
        ("pedestrian", "s", "a", 1), ("pedestrian", "t", "b", 2), ("bicycle", "s", "b", 1)]
    with pytest.raises(ValueError, match="cluster"):
        summary_rows(err, valid, seed=0, **{**kw, "cluster": ["x"]})
