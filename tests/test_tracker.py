"""Tests of sim.tracking.tracker, sim.tracking.ukf and sim.tracking.perception: CTRA model, batched UKF vs filterpy,
perception, tracker life cycle,
determinism, tracking accuracy on synthetic and SUMO trajectories."""

from __future__ import annotations

import dataclasses
import os
import subprocess

import numpy as np
import pytest

from sim.tracking import perception as P
from sim.tracking import tracker as T
from sim.tracking import ukf as U
from sim.types import ActorStates, ActorType, sumo_angle_to_heading, wrap_angle
from tests.determinism import check_tracker_determinism

PED, BIKE, VEH, EGO = (int(t) for t in ActorType)


def make_states(ids, types, xy_m, heading_rad, speed_mps=None) -> ActorStates:
    """ActorStates built in code (box size from type)."""
    n = len(ids)
    types = np.asarray(types, np.int8)
    length = np.array([0.5, 1.8, 4.5, 4.5])[types]
    width = np.array([0.5, 0.6, 1.8, 1.8])[types]
    speed = np.zeros(n) if speed_mps is None else np.asarray(speed_mps, float)
    return ActorStates(np.array(ids, dtype=object), types, np.asarray(xy_m, float).reshape(n, 2),
                       np.asarray(heading_rad, float), speed, length, width)


def ctra_truth(x0, ticks, dt_s=0.1, *, yaw_rate_fn=None, accel_fn=None) -> np.ndarray:
    """(ticks, 6) CTRA ground truth with time-varying yaw rate / accel (exact per tick)."""
    x = np.array(x0, float)
    out = []
    for k in range(ticks):
        if yaw_rate_fn is not None:
            x[5] = yaw_rate_fn(k * dt_s)
        if accel_fn is not None:
            x[4] = accel_fn(k * dt_s)
        out.append(x.copy())
        x = U.motion_model(x, dt_s)
    return np.array(out)


# --------------------------------------------------------------------------- CTRA model


def _integrate(x, dt_s, n=20000):
    t = np.linspace(0.0, dt_s, n + 1)
    th, v = x[2] + x[5] * t, x[3] + x[4] * t
    return x[0] + np.trapezoid(v * np.cos(th), t), x[1] + np.trapezoid(v * np.sin(th), t)


@pytest.mark.parametrize("yaw_rate", [0.0, 1e-12, -1e-7, 0.999e-3, -1.001e-3, 0.3, -2.0, 6.0])
def test_motion_model_matches_numerical_integral(yaw_rate):
    # dt 0.1 s puts yaw rate 1e-3 on the series / closed-form switch (|phi| = 1e-4).
    x = np.array([3.0, -2.0, 2.9, 7.0, -1.5, yaw_rate])
    for dt_s in (0.1, 1.5):
        out = U.motion_model(x, dt_s)
        np.testing.assert_allclose(out[:2], _integrate(x, dt_s), atol=1e-7)
        assert out[2] == pytest.approx(float(wrap_angle(2.9 + yaw_rate * dt_s)))
        assert out[3] == pytest.approx(7.0 - 1.5 * dt_s)
        np.testing.assert_array_equal(out[4:], x[4:])


def test_motion_model_is_vectorised_and_continuous_at_switch():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(4, 5, 6))
    batched = U.motion_model(x, 0.1)
    single = np.array([[U.motion_model(x[i, j], 0.1) for j in range(5)] for i in range(4)])
    np.testing.assert_array_equal(batched, single)
    lo, hi = x[0, 0].copy(), x[0, 0].copy()
    lo[5], hi[5] = 1e-3 - 1e-12, 1e-3 + 1e-12
    assert np.abs(U.motion_model(lo, 0.1) - U.motion_model(hi, 0.1))[:2].max() < 1e-12


def test_residual_and_mean_wrap_heading():
    a, b = np.array([0, 0, np.pi - 0.1, 0, 0, 0]), np.array([0, 0, -np.pi + 0.1, 0, 0, 0])
    assert U.state_residual(a, b)[2] == pytest.approx(-0.2)
    sig = np.array([[0, 0, np.pi - 0.1], [0, 0, -np.pi + 0.1]])
    assert abs(abs(U.meas_mean(sig, np.array([0.5, 0.5]))[2]) - np.pi) < 1e-12


# --------------------------------------------------------------------------- UKF vs filterpy


@pytest.mark.slow
def test_merwe_points_match_filterpy():
    from filterpy.kalman import MerweScaledSigmaPoints

    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, 6, 6))
    p = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(6)
    x = rng.normal(size=(3, 6))
    ref = MerweScaledSigmaPoints(6, alpha=0.3, beta=2.0, kappa=1.0)
    wm, wc = U.merwe_weights(6, 0.3, 2.0, 1.0)
    np.testing.assert_allclose(wm, ref.Wm, rtol=1e-14)
    np.testing.assert_allclose(wc, ref.Wc, rtol=1e-14)
    ours = U.merwe_sigma_points(x, p, 0.3, 1.0)
    for i in range(3):
        np.testing.assert_allclose(ours[i], ref.sigma_points(x[i], p[i]), atol=1e-12)


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (0.5, 2.0, 1.0)])
def test_batched_ukf_matches_filterpy(alpha, beta, kappa):
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    rng = np.random.default_rng(3)
    cfg = T.TRACKER_DEFAULT
    types = np.array([PED, BIKE, VEH, PED, VEH])
    n, dt_s, steps = len(types), 0.1, 50
    # headings near +-pi so the wrap is exercised; curving, accelerating truth
    x0 = np.array([[0, 0, 3.1, 1.3, 0.1, 0.4], [5, 1, -3.0, 5.0, 0.5, -0.3],
                   [-4, 2, 0.5, 10.0, -1.0, 0.2], [1, 1, -1.0, 0.8, 0.0, -1.0],
                   [9, -3, 3.0, 12.0, 0.3, 0.05]], float)
    q_all = U.process_noise(dt_s, cfg.per_type("jerk_std_mps3"), cfg.per_type("yaw_accel_std_rps2"),
                            cfg.per_type("pos_std_mps"))[types]
    r_std = np.stack([cfg.per_type("pos_noise_m"), cfg.per_type("pos_noise_m"),
                      cfg.per_type("heading_noise_rad")], axis=1)[types]
    r_all = np.einsum("ni,ij->nij", r_std ** 2, np.eye(3))
    p0 = np.einsum("ni,ij->nij", np.tile([0.2, 0.2, 0.3, 3.0, 1.0, 0.5], (n, 1)) ** 2, np.eye(6))
    ukf = U.BatchedUKF(x0 + rng.normal(size=x0.shape) * 0.1, p0.copy(), alpha=alpha, beta=beta,
                       kappa=kappa)
    refs = []
    for i in range(n):
        pts = MerweScaledSigmaPoints(6, alpha=alpha, beta=beta, kappa=kappa)
        f = UnscentedKalmanFilter(6, 3, dt_s, U.measurement_model, U.motion_model, pts,
                                  x_mean_fn=U.state_mean, z_mean_fn=U.meas_mean,
                                  residual_x=U.state_residual, residual_z=U.meas_residual,
                                  state_add=U.state_add)
        f.x, f.P, f.Q, f.R = ukf.x[i].copy(), p0[i].copy(), q_all[i], r_all[i]
        refs.append(f)
    truth = x0.copy()
    n_masked = 0
    for _ in range(steps):
        truth = U.motion_model(truth, dt_s)
        z = U.measurement_model(truth) + rng.normal(size=(n, 3)) * r_std
        z[:, 2] = wrap_angle(z[:, 2])
        mask = rng.random(n) > 0.2
        n_masked += int((~mask).sum())
        ukf.predict(dt_s, q_all)
        ukf.update(z, r_all, mask)
        for i, f in enumerate(refs):
            f.predict()
            f.update(z[i] if mask[i] else None)
            np.testing.assert_allclose(ukf.x[i], f.x, atol=1e-6, rtol=1e-6)
            np.testing.assert_allclose(ukf.P[i], f.P, atol=1e-6, rtol=1e-6)
    assert n_masked > 10  # dropouts were exercised


# --------------------------------------------------------------------------- perception


def test_config_validation():
    for bad in ({"ped_pos_noise_m": -0.1}, {"dropout_prob": 1.0}, {"max_missed_ticks": 0},
                {"min_updates_valid": 1.5}, {"veh_jerk_std_mps3": float("nan")},
                {"sensor_range_m": True}, {"ukf_alpha": 0.0}, {"ukf_kappa": -6.0},
                {"reset_nis": float("inf")}):
        (field,) = bad
        with pytest.raises(ValueError, match=f"^{field}: must be "):
            T.TrackerConfig(**bad)
    assert T.TrackerConfig(sensor_range_m=50).sensor_range_m == 50


def test_perception_noise_dropouts_ego_and_range():
    n = 20000
    types = np.resize([PED, BIKE, VEH, EGO], n)
    xy = np.zeros((n, 2))
    xy[:, 0] = np.linspace(0, 100, n)
    states = make_states([f"a{i}" for i in range(n)], types, xy, np.full(n, 3.1))
    det = P.Perception(T.TRACKER_DEFAULT, seed=0).detect(states)
    det.validate()
    assert not det.valid[types == EGO].any()
    assert abs(1 - det.valid[types != EGO].mean() - 0.05) < 0.01
    cfg = T.TRACKER_DEFAULT
    for t, pos, head in ((PED, cfg.ped_pos_noise_m, cfg.ped_heading_noise_rad),
                         (BIKE, cfg.bike_pos_noise_m, cfg.bike_heading_noise_rad),
                         (VEH, cfg.veh_pos_noise_m, cfg.veh_heading_noise_rad)):
        m = det.valid & (types == t)
        assert np.std(det.xy_m[m] - xy[m]) == pytest.approx(pos, rel=0.05)
        assert np.std(wrap_angle(det.heading_rad[m] - 3.1)) == pytest.approx(head, rel=0.05)
    ranged = P.Perception(T.TrackerConfig(sensor_range_m=30.0, dropout_prob=0.0), seed=0)
    det = ranged.detect(states, ego_xy_m=np.array([0.0, 0.0]))
    np.testing.assert_array_equal(det.valid, (xy[:, 0] <= 30.0) & (types != EGO))


# --------------------------------------------------------------------------- tracker


def _rmse(err_xy: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err_xy ** 2, axis=-1))))


def _run(tracker, truths, types, warmup=10):
    """Track (ticks, N, 6) truths; returns tracked and detected position RMSE per actor."""
    trk_err, det_err = [[] for _ in types], [[] for _ in types]
    for k in range(truths.shape[0]):
        s = make_states([f"a{i}" for i in range(len(types))], types, truths[k, :, :2],
                        truths[k, :, 2], truths[k, :, 3])
        fr = tracker.step(k * 0.1, s)
        for i in range(len(types)):
            if fr.det_valid[i]:
                det_err[i].append(fr.det_xy_m[i] - truths[k, i, :2])
            if fr.trk_valid[i] and k >= warmup:
                trk_err[i].append(fr.xy_m[i] - truths[k, i, :2])
    return [_rmse(np.array(e)) for e in trk_err], [_rmse(np.array(e)) for e in det_err]


def test_tracking_beats_raw_detections_on_curving_trajectories():
    ticks = 300
    ped = ctra_truth([0, 0, 0, 1.4, 0, 0.14], ticks)  # 10 m circle
    bike = ctra_truth([0, 0, 1, 5.0, 0, 0], ticks, yaw_rate_fn=lambda t: 0.3 * np.sin(0.4 * t))
    veh = ctra_truth([0, 0, 2, 8.0, 0, 0], ticks, yaw_rate_fn=lambda t: 0.2 * np.sin(0.3 * t),
                     accel_fn=lambda t: 1.0 * np.cos(0.2 * t))
    truths = np.stack([ped, bike, veh], axis=1)  # (T, 3, 6)
    trk, det = _run(T.Tracker(T.TRACKER_DEFAULT, seed=4), truths, [PED, BIKE, VEH])
    for name, a, b in zip(("ped", "bike", "veh"), trk, det):
        assert a < 0.75 * b, f"{name}: tracked RMSE {a:.3f} m vs detection RMSE {b:.3f} m"


def test_noiseless_preset_tracks_ground_truth_closely():
    truth = ctra_truth([0, 0, 0.5, 8.0, 0.5, 0.1], 60)[:, None]  # (T, 1, 6)
    trk, det = _run(T.Tracker(T.TRACKER_NOISELESS, seed=0), truth, [VEH], warmup=20)
    assert det[0] == 0.0 and trk[0] < 0.01


def _frames(ticks=60, seed=5):
    rng = np.random.default_rng(seed)
    n = 8
    types = np.resize([PED, BIKE, VEH, EGO], n)
    xy0 = rng.uniform(-20, 20, (n, 2))
    vel = rng.normal(size=(n, 2))
    out = []
    for k in range(ticks):
        keep = [i for i in range(n) if not (i == 2 and 20 <= k < 30)]  # actor a2 leaves a while
        xy = xy0 + vel * k * 0.1
        s = make_states([f"a{i}" for i in keep], types[keep], xy[keep],
                        np.arctan2(vel[keep, 1], vel[keep, 0]), np.hypot(*vel[keep].T))
        out.append((k * 0.1, s))
    return out


def test_same_seed_same_outputs_other_seed_differs():
    frames = _frames()
    check_tracker_determinism(frames, T.TRACKER_DEFAULT, seed=7)
    a = [T.Tracker(seed=7).step(t, s) for t, s in frames[:3]]
    b = [T.Tracker(seed=8).step(t, s) for t, s in frames[:3]]
    assert not np.array_equal(a[-1].det_xy_m, b[-1].det_xy_m)


def test_birth_death_validity_and_row_alignment():
    cfg = T.TrackerConfig(dropout_prob=0.0, sensor_range_m=50.0, max_missed_ticks=3,
                          min_updates_valid=2)
    tr = T.Tracker(cfg, seed=0)
    ego_xy = np.zeros(2)
    seen = []
    for k in range(30):
        # 'far' is out of range on ticks 5..11 (7 misses > 3 -> death, rebirth at 12);
        # 'gone' is absent on ticks 15..16; input order reverses every other tick.
        far_x = 80.0 if 5 <= k < 12 else 10.0
        rows = [("ego", EGO, (0.0, 0.0), 0.0), ("far", PED, (far_x, 0.0), 0.0),
                ("gone", VEH, (0.0, 5.0 + k), np.pi / 2)]  # gone drives north at 10 m/s
        if 15 <= k < 17:
            rows = rows[:2]
        if k % 2:
            rows = rows[::-1]
        ids, types, xy, heading = zip(*rows)
        s = make_states(ids, types, np.array(xy), np.array(heading), np.ones(len(ids)))
        fr = tr.step(k * 0.1, s, ego_xy_m=ego_xy)
        fr.validate()
        np.testing.assert_array_equal(fr.actor_ids, s.actor_ids)
        got = dict(zip(fr.actor_ids, zip(fr.det_valid, fr.trk_valid)))
        seen.append((got, tr.num_tracks))
        if got.get("gone", (False, False))[1]:
            i = list(fr.actor_ids).index("gone")
            assert np.linalg.norm(fr.xy_m[i] - s.xy_m[i]) < 1.0  # row holds gone's own track
        e = list(fr.actor_ids).index("ego")
        np.testing.assert_array_equal(fr.xy_m[e], [0.0, 0.0])
    far = [g["far"] for g, _ in seen]
    assert far[0] == (True, False) and far[1] == (True, True)  # valid after 2 updates
    assert [v for _, v in far[5:7]] == [True, True]  # coasting through misses 1 and 2
    assert [v for _, v in far[7:12]] == [False] * 5  # third miss kills it
    assert far[12] == (True, False) and far[13] == (True, True)  # reborn, needs 2 updates again
    assert all(g["ego"] == (False, True) for g, _ in seen)  # ego: never detected, always valid
    assert "gone" not in seen[15][0] and seen[15][1] == seen[14][1] - 1  # leaving kills at once
    assert seen[17][0]["gone"] == (True, False)  # new track on return


def test_innovation_gate_resets_position_after_a_jump():
    # a vehicle driving east at 10 m/s jumps one lane (3.2 m) north at tick 30, as SUMO lane
    # changes do without the sublane model
    truth = ctra_truth([0, 0, 0, 10.0, 0, 0], 40)
    truth[30:, 1] += 3.2
    errs = {}  # mean tracked position error over the 10 ticks after the jump
    for reset in (30.0, 0.0):
        tr = T.Tracker(T.TrackerConfig(dropout_prob=0.0, reset_nis=reset), seed=1)
        err = []
        for k in range(40):
            fr = tr.step(k * 0.1, make_states(["v"], [VEH], truth[k, :2], truth[k, 2:3], truth[k, 3:4]))
            err.append(np.linalg.norm(fr.xy_m[0] - truth[k, :2]))
        errs[reset] = float(np.mean(err[30:]))
    assert errs[30.0] < 0.5 and errs[0.0] > 0.9, errs


def test_fast_wrap_matches_types_convention():
    a = np.concatenate([np.linspace(-20, 20, 10001), [np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.0]])
    np.testing.assert_allclose(U._wrap(a), wrap_angle(a), atol=1e-12)
    assert U._wrap(np.array([-np.pi]))[0] == np.pi


def test_step_rejects_bad_input():
    tr = T.Tracker(seed=0)
    s = make_states(["a", "b"], [PED, VEH], np.zeros((2, 2)), np.zeros(2))
    tr.step(1.0, s)
    with pytest.raises(ValueError, match="t_s"):
        tr.step(1.0, s)
    with pytest.raises(ValueError, match="unique"):
        tr.step(1.1, make_states(["a", "a"], [PED, VEH], np.zeros((2, 2)), np.zeros(2)))
    with pytest.raises(ValueError, match="actor_type"):
        tr.step(1.2, dataclasses.replace(s, actor_type=np.array([0, 9], np.int8)))
    empty = tr.step(1.3, ActorStates.empty())
    assert empty.num == 0 and tr.num_tracks == 0


# --------------------------------------------------------------------------- SUMO


ROUTES = """<routes>
  <vType id="car" vClass="passenger"/>
  <person id="p0" depart="0"><walk from="A0B0" to="B1B2"/></person>
  <person id="p1" depart="0"><walk from="C1B1" to="A1A2"/></person>
  <trip id="v0" type="car" depart="0" from="A0B0" to="B1C1"/>
  <trip id="v1" type="car" depart="1" from="C2B2" to="B1A1"/>
  <person id="p2" depart="1"><walk from="B0B1" to="C1C2"/></person>
  <trip id="v2" type="car" depart="2" from="A1B1" to="B2C2"/>
  <person id="p3" depart="2"><walk from="B2B1" to="A0B0"/></person>
  <trip id="v3" type="car" depart="3" from="C0C1" to="B1A1"/>
</routes>
"""


def _sumo_states(libsumo) -> ActorStates:
    rows = []
    for vid in libsumo.vehicle.getIDList():
        (x, y), h = libsumo.vehicle.getPosition(vid), float(sumo_angle_to_heading(libsumo.vehicle.getAngle(vid)))
        length = libsumo.vehicle.getLength(vid)  # position is the front bumper: shift back
        rows.append((vid, VEH, x - 0.5 * length * np.cos(h), y - 0.5 * length * np.sin(h), h,
                     libsumo.vehicle.getSpeed(vid), length, libsumo.vehicle.getWidth(vid)))
    for pid in libsumo.person.getIDList():
        (x, y), h = libsumo.person.getPosition(pid), float(sumo_angle_to_heading(libsumo.person.getAngle(pid)))
        rows.append((pid, PED, x, y, h, libsumo.person.getSpeed(pid), libsumo.person.getLength(pid),
                     libsumo.person.getWidth(pid)))
    if not rows:
        return ActorStates.empty()
    ids, types, x, y, h, v, length, width = zip(*rows)
    return ActorStates(np.array(ids, dtype=object), np.array(types, np.int8),
                       np.stack([x, y], axis=1), np.array(h), np.array(v), np.array(length),
                       np.array(width))


@pytest.mark.sumo
def test_tracker_on_sumo_grid(tmp_path):
    import libsumo
    import sumo

    net, rou = tmp_path / "grid.net.xml", tmp_path / "grid.rou.xml"
    netgenerate = os.path.join(sumo.SUMO_HOME, "bin", "netgenerate")
    subprocess.run([netgenerate, "--grid", "--grid.number", "3", "--grid.length", "100",
                    "--sidewalks.guess", "--crossings.guess", "--tls.guess", "--no-turnarounds",
                    "-o", str(net)], check=True, capture_output=True)
    rou.write_text(ROUTES)
    libsumo.start(["sumo", "-n", str(net), "-r", str(rou), "--step-length", "0.1",
                   "--no-step-log", "--no-warnings", "--seed", "1"])
    tracker = T.Tracker(T.TRACKER_DEFAULT, seed=11)
    err = {PED: ([], []), VEH: ([], [])}  # type -> (tracked, detected) position errors
    try:
        for _ in range(300):
            libsumo.simulationStep()
            s = _sumo_states(libsumo)
            fr = tracker.step(libsumo.simulation.getTime(), s)
            for t, (trk, det) in err.items():
                m = s.actor_type == t
                trk.append((fr.xy_m - s.xy_m)[m & fr.trk_valid])
                det.append((fr.det_xy_m - s.xy_m)[m & fr.det_valid])
    finally:
        libsumo.close()
    for t, (trk, det) in err.items():
        trk, det = np.concatenate(trk), np.concatenate(det)
        assert len(trk) > 300 and len(det) > 300, ActorType(t).label
        print(f"{ActorType(t).label}: tracked {_rmse(trk):.3f} m, detected {_rmse(det):.3f} m, n={len(trk)}")
        assert _rmse(trk) < _rmse(det), f"{ActorType(t).label}: {_rmse(trk):.3f} vs {_rmse(det):.3f}"


def test_batched_ukf_checks_shapes_before_its_compiled_loops():
    ukf = U.BatchedUKF(np.zeros((3, 6)), np.tile(np.eye(6), (3, 1, 1)))
    with pytest.raises(ValueError, match="z"):
        ukf.update(np.zeros((2, 3)), np.eye(3))
    with pytest.raises(ValueError, match="mask"):
        ukf.update(np.zeros((3, 3)), np.eye(3), np.ones(2, bool))
    ukf.P = ukf.P[:2]  # the owner gathered x and P inconsistently
    with pytest.raises(ValueError, match="disagree"):
        ukf.predict(0.1, np.eye(6))
    with pytest.raises(ValueError, match="want"):
        U.merwe_sigma_points(np.zeros((2, 4)), np.tile(np.eye(4), (2, 1, 1)), 1.0, 0.0)


def test_batched_ukf_repairs_a_covariance_without_cholesky_factor():
    """A covariance with a negative eigenvalue has the eigenvalues of (lambda + n) P clipped to
    >= 1e-9 and is predicted like the repaired matrix; one that stays without a factor after
    that raises, as NumPy's did."""
    p = np.tile(np.eye(6), (2, 1, 1))
    p[1, 3, 3] = -1e-3  # row 1 has no Cholesky factor
    ukf = U.BatchedUKF(np.zeros((2, 6)), p.copy())
    ukf.predict(0.1, np.zeros((6, 6)))
    fixed = p[1].copy()
    fixed[3, 3] = 1e-9 / 6.0  # lambda + n = alpha^2 (n + kappa) = 6
    ref = U.BatchedUKF(np.zeros((1, 6)), fixed[None])
    ref.predict(0.1, np.zeros((6, 6)))
    np.testing.assert_allclose(ukf.x[1], ref.x[0], atol=1e-12)
    np.testing.assert_allclose(ukf.P[1], ref.P[0], atol=1e-12)
    bad = U.BatchedUKF(np.zeros((1, 6)), np.full((1, 6, 6), np.nan))
    with pytest.raises(np.linalg.LinAlgError):
        bad.predict(0.1, np.zeros((6, 6)))
