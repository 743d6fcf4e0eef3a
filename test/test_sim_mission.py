"""Whole missions: tiny preset timing, determinism, GT/DR, drift statistics, revisit overlap, bag contents, CLI."""
import json
import math
import time

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.base import ConfigError
from bathy_lc_ros.config.sim import DrConfig
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader
from bathy_lc_ros.io.pointcloud2 import FLOAT32, read_fields
from bathy_lc_ros.io.typestore import typestore
from bathy_lc_ros.sim.dead_reckoning import simulate_dr
from bathy_lc_ros.sim.mission import (DR_TOPIC, GT_TOPIC, PING_TOPIC, TF_STATIC_TOPIC, georeferenced_cloud,
                                      interpolate_poses, odometry_cdr_batch, sidecar_paths, simulate_mission,
                                      write_mission_bag)
from bathy_lc_ros.sim.presets import PRESETS, apply_overrides, get_preset, parse_terrain_mix

MINI = {"survey": {"num_lines": 2, "line_length_m": 250.0}, "mbes": {"num_beams": 64}}


@pytest.fixture(scope="session")
def tiny():
    t0 = time.perf_counter()
    m = simulate_mission(get_preset("tiny"), seed=0)
    return m, time.perf_counter() - t0


@pytest.fixture(scope="session")
def tiny_bag(tiny, tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "tiny_bag"
    write_mission_bag(tiny[0], path)
    return path


def test_tiny_preset_simulates_in_a_few_seconds(tiny):
    m, dt = tiny
    assert dt < 30.0  # ~2 s unloaded; generous for a loaded 2-core machine
    md = m.metadata
    assert md["preset"] == "tiny" and md["seed"] == 0
    assert 1500 < len(m.pings) < 8000 and md["mbes"]["num_beams"] == 256
    assert 0.3 < md["survey"]["duration_s"] / 3600 < 1.0
    assert md["survey"]["num_lines"] == 4 and md["survey"]["num_revisit_lines"] == 1


def test_revisit_line_really_overlaps_earlier_lines(tiny):
    m, _ = tiny
    rv = m.metadata["revisit"]
    assert rv["footprint_overlap_fraction"] > 0.7
    assert rv["overlap_length_m"] > 300.0
    # Independent check from GT: revisit nadirs fall inside the swath of an earlier line.
    track = m.gt_ping_poses[:, :2, 3]
    first_rev = int(np.argmax(m.is_revisit))
    earlier = np.flatnonzero((np.arange(len(m.pings)) < first_rev) & (m.line_ids >= 0))
    half_swath = m.metadata["survey"]["nominal_swath_width_m"] / 2
    rev = np.flatnonzero(m.is_revisit)
    d = np.min(np.linalg.norm(track[rev, None, :] - track[None, earlier[::5], :], axis=2), axis=1)
    assert np.mean(d < half_swath) > 0.7
    # Line labels: 4 lawn-mower lines, then the revisit line (index 4), turns are -1.
    assert set(np.unique(m.line_ids)) == {-1, 0, 1, 2, 3, 4}
    assert np.all(m.line_ids[m.is_revisit] == 4) and not np.any(m.is_revisit[m.line_ids < 4])
    (iv,) = m.metadata["revisit_intervals_ns"]
    st = m.ping_stamps_ns
    np.testing.assert_array_equal((st >= iv[0]) & (st <= iv[1]), m.is_revisit)
    assert [ln["id"] for ln in m.metadata["lines"]] == [0, 1, 2, 3, 4] and m.metadata["lines"][4]["revisit"]


def test_gt_and_dr_start_equal_then_diverge(tiny):
    m, _ = tiny
    assert np.array_equal(m.gt.stamps_ns, m.dr.stamps_ns)
    assert np.all(np.diff(m.gt.stamps_ns) > 0)
    np.testing.assert_allclose(m.dr.poses[0], m.gt.poses[0], atol=1e-12)
    err = np.linalg.norm(m.dr.poses[:, :3, 3] - m.gt.poses[:, :3, 3], axis=1)
    d = m.metadata["dr_drift"]
    assert d["max_position_error_m"] == pytest.approx(err.max())
    assert d["final_position_error_m"] > 1.0 and d["max_position_error_m"] > 5.0
    assert all(geo.is_rigid(T) for T in m.dr.poses[::500])
    # The revisit is off by metres in DR (what loop closure has to fix).
    assert m.metadata["revisit"]["dr_offset_median_m"] > 2.0
    # Odometry rate 10 Hz over the whole mission.
    assert np.median(np.diff(m.gt.stamps_ns)) == 100_000_000


def test_motion_attitude_and_ping_timing_are_realistic(tiny):
    m, _ = tiny
    cfg = m.config
    P = m.gt.poses
    t = (m.gt.stamps_ns - m.gt.stamps_ns[0]) * 1e-9
    v = np.linalg.norm(np.diff(P[:, :2, 3], axis=0), axis=1) / np.diff(t)
    assert np.median(v) == pytest.approx(cfg.survey.speed_mps, rel=1e-3)
    rpy = np.array([geo.R_to_rpy(T[:3, :3]) for T in P[::20]])
    roll = np.degrees(np.abs(rpy[:, 0]))
    assert 0.5 < roll.max() < 1.5 and np.median(np.degrees(np.abs(rpy[:, 1]))) < 3.0
    # Constant altitude over the seabed below base_link (terrain following, smoothed).
    alt = P[:, 2, 3] - m.terrain.height(P[:, 0, 3], P[:, 1, 3])
    assert abs(np.median(alt) - cfg.survey.altitude_m) < 2.0 and alt.min() > 30.0
    # Ping period = decimation x (two-way time of the outer beam + overhead).
    half = math.radians(cfg.mbes.swath_deg / 2)
    expect = cfg.mbes.ping_decimation * (2 * (cfg.survey.altitude_m + 0.5) / math.cos(half) / 1480.0
                                         + cfg.mbes.ping_overhead_s)
    assert np.median(np.diff(m.ping_stamps_ns)) * 1e-9 == pytest.approx(expect, rel=0.05)


def test_constant_depth_mode_holds_depth():
    cfg = apply_overrides(get_preset("tiny"), {**MINI, "survey": {**MINI["survey"], "mode": "depth",
                                                                  "depth_m": 540.0}})
    m = simulate_mission(cfg, 2)
    np.testing.assert_allclose(m.gt.poses[:, 2, 3], -540.0)
    assert m.metadata["survey"]["altitude_min_m"] > 20.0 and len(m.pings) > 100


def test_pings_and_georeferenced_cloud_lie_on_the_seabed(tiny):
    m, _ = tiny
    stamps = m.ping_stamps_ns
    assert np.all(np.diff(stamps) > 0) and stamps[0] >= m.gt.stamps_ns[0] and stamps[-1] <= m.gt.stamps_ns[-1]
    assert all(p.points.dtype == np.float32 and p.frame_id == "mbes_link" for p in m.pings[:50])
    pts, idx, track = georeferenced_cloud(m, "gt")
    assert pts.shape == (sum(len(p.points) for p in m.pings), 3) and len(track) == len(m.pings)
    assert np.all(np.diff(idx) >= 0)
    resid = pts[:, 2] - m.terrain.height(pts[:, 0], pts[:, 1])
    assert np.median(np.abs(resid)) < 0.2  # noise ~0.1-0.5 m; ~1 % outliers
    assert np.mean(np.abs(resid) > 5.0) < 0.03
    # GT poses at ping stamps agree with the interpolated 10 Hz GT trajectory.
    Ti = interpolate_poses(m.gt, stamps[::50])
    np.testing.assert_allclose(Ti[:, :3, 3], m.gt_ping_poses[::50, :3, 3], atol=0.05)
    pd, _, tr_dr = georeferenced_cloud(m, "dr")
    assert pd.shape == pts.shape and not np.allclose(tr_dr[-1], track[-1], atol=1.0)
    with pytest.raises(ValueError):
        georeferenced_cloud(m, "both")


def test_simulation_is_deterministic_for_a_seed():
    cfg = apply_overrides(get_preset("tiny"), MINI)
    a, b = simulate_mission(cfg, 7), simulate_mission(cfg, 7)
    c = simulate_mission(cfg, 8)
    np.testing.assert_array_equal(a.terrain.heights, b.terrain.heights)
    np.testing.assert_array_equal(a.gt.poses, b.gt.poses)
    np.testing.assert_array_equal(a.dr.poses, b.dr.poses)
    assert len(a.pings) == len(b.pings)
    for p, q in zip(a.pings, b.pings):
        assert p.stamp_ns == q.stamp_ns
        np.testing.assert_array_equal(p.points, q.points)
    for p, q in zip(a.intensities, b.intensities):
        np.testing.assert_array_equal(p, q)
    assert not np.array_equal(a.terrain.heights, c.terrain.heights)
    assert not np.array_equal(a.dr.poses, c.dr.poses)


def test_existing_presets_give_the_same_missions_as_before():
    """A cut-down tiny mission against its reference (terrain, GT and DR tracks, ping stamps, points), sampled and
    compared at float32 resolution (bit-exact hashes differ between CPUs: test/helpers/sim_reference.py)."""
    from helpers.sim_reference import assert_matches, mission_fingerprint, reference, tiny_mission

    got, want = mission_fingerprint(tiny_mission()), reference()["tiny_mission"]
    assert got["stamps"] == want["stamps"]
    for k, tol in (("terrain", 1e-3), ("gt", 1e-4), ("dr", 1e-4), ("points", 1e-3)):
        assert_matches(got[k], want[k], tol, k)


@pytest.mark.parametrize("mode,altitude", [("altitude", 40.0), ("altitude", 50.0), ("depth", 45.0)])
def test_shallow_seabed_at_40_to_50_m_altitude(mode, altitude):
    over = {"terrain": {"mean_depth_m": 150.0, "fractal_rms_m": 1.0, "ridge_density_per_km2": 0.0},
            "survey": {**MINI["survey"], "mode": mode, "altitude_m": altitude, "depth_m": 150.0 - altitude},
            "mbes": MINI["mbes"]}
    m = simulate_mission(apply_overrides(get_preset("tiny"), over), 1)
    P = m.gt.poses
    alt = P[:, 2, 3] - m.terrain.height(P[:, 0, 3], P[:, 1, 3])
    assert abs(np.median(alt) - altitude) < 3.0 and alt.min() > 20.0
    assert 90.0 < -P[:, 2, 3].max() and -P[:, 2, 3].min() < 120.0
    sv = m.metadata["survey"]
    # Lines planned from the 40-50 m altitude: a narrower swath, closer lines; the revisit still overlaps.
    assert sv["nominal_swath_width_m"] == pytest.approx(2 * altitude * math.tan(math.radians(60.0)), rel=1e-6)
    assert m.metadata["revisit"]["footprint_overlap_fraction"] > 0.5
    assert 140.0 < m.metadata["terrain"]["surveyed"]["depth_mean_m"] < 160.0
    pts, _, _ = georeferenced_cloud(m, "gt")
    assert np.median(np.abs(pts[:, 2] - m.terrain.height(pts[:, 0], pts[:, 1]))) < 0.2


def test_shallow_seabed_config_errors():
    with pytest.raises(ConfigError, match="above the sea surface"):
        simulate_mission(apply_overrides(get_preset("tiny"), {**MINI, "terrain": {"mean_depth_m": 30.0}}), 0)
    with pytest.raises(ConfigError, match="above the mean seabed"):
        simulate_mission(apply_overrides(get_preset("tiny"), {
            **MINI, "terrain": {"mean_depth_m": 150.0},
            "survey": {**MINI["survey"], "mode": "depth", "depth_m": 140.0}}), 0)
    with pytest.raises(ConfigError, match="altitude_m"):
        apply_overrides(get_preset("tiny"), {"survey": {"altitude_m": 5.0}})


def test_depth_envelope_holds_the_vehicle_below_min_depth_over_a_shoal():
    """A plan that would surface (55 m deep seabed, 50 m altitude) flies with survey.min_depth_m: the vehicle
    holds that depth where it must, follows the seabed at its altitude elsewhere, never closer than min_altitude_m;
    a seabed too shallow for that is a clear error."""
    cfg = apply_overrides(get_preset("tiny"), {**MINI, "terrain": {"mean_depth_m": 55.0},
                                               "survey": {**MINI["survey"], "min_depth_m": 8.0, "min_altitude_m": 10.0}})
    m = simulate_mission(cfg, 0)
    z = m.gt.poses[:, 2, 3]
    alt = z - m.terrain.height(m.gt.poses[:, 0, 3], m.gt.poses[:, 1, 3])
    assert z.max() <= -8.0 + 1e-6 and np.mean(z > -8.1) > 0.2  # held at the envelope for part of the mission
    assert alt.min() >= 10.0 and np.median(alt[z < -8.5]) == pytest.approx(50.0, abs=3.0)  # elsewhere at 50 m
    with pytest.raises(ConfigError, match="min_depth_m"):
        simulate_mission(apply_overrides(cfg, {"terrain": {"mean_depth_m": 15.0}}), 0)


def _straight(T=3600.0, rate=10.0, v=2.0, heading=0.7):
    t = np.arange(0.0, T + 1e-9, 1.0 / rate)
    vw = np.column_stack([np.full_like(t, v * math.cos(heading)), np.full_like(t, v * math.sin(heading)),
                          np.zeros_like(t)])
    xyz = np.column_stack([vw[:, 0] * t, vw[:, 1] * t, np.full_like(t, -550.0)])
    rpy = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, heading)])
    vb = np.column_stack([np.full_like(t, v), np.zeros_like(t), np.zeros_like(t)])
    return t, xyz, rpy, vw, vb


_QUIET = dict(heading_bias_deg=0.0, heading_rw_deg_per_sqrt_h=0.0, velocity_scale_error=0.0,
              velocity_noise_mps=0.0, velocity_bias_mps=(0.0, 0.0), depth_drift_m_per_h=0.0, tide_amplitude_m=0.0,
              depth_noise_m=0.0, attitude_noise_deg=0.0)


def test_dr_drift_statistics_recover_the_configured_parameters():
    t, xyz, rpy, vw, vb = _straight()
    g = np.random.default_rng(0)
    # Heading (course) bias: DR displacement is rotated by exactly the bias; attitude starts true.
    dr = simulate_dr(DrConfig(**{**_QUIET, "heading_bias_deg": 1.5}), t, xyz, rpy, vw, vb, g)
    dp, gp = dr.xyz[-1, :2] - dr.xyz[0, :2], xyz[-1, :2] - xyz[0, :2]
    ang = math.degrees(math.atan2(gp[0] * dp[1] - gp[1] * dp[0], gp @ dp))
    assert ang == pytest.approx(1.5, abs=1e-6)
    np.testing.assert_allclose(dr.xyz[0], xyz[0])
    # Velocity scale error with noise: |DR displacement| / |GT displacement| = 1 + scale.
    dr = simulate_dr(DrConfig(**{**_QUIET, "velocity_scale_error": 0.006, "velocity_noise_mps": 0.03}),
                     t, xyz, rpy, vw, vb, g)
    ratio = np.linalg.norm(dr.xyz[-1, :2] - dr.xyz[0, :2]) / np.linalg.norm(gp)
    assert ratio - 1.0 == pytest.approx(0.006, abs=3e-4)
    # Heading random walk: increments of the yaw error have std sigma * sqrt(dt).
    dr = simulate_dr(DrConfig(**{**_QUIET, "heading_rw_deg_per_sqrt_h": 2.0}), t, xyz, rpy, vw, vb, g)
    inc = np.diff(np.degrees(dr.rpy[:, 2] - rpy[:, 2]))
    assert inc.std() / math.sqrt(0.1 / 3600.0) == pytest.approx(2.0, rel=0.03)
    assert dr.rpy[0, 2] == rpy[0, 2]
    # Constant velocity bias: error = bias * time.
    dr = simulate_dr(DrConfig(**{**_QUIET, "velocity_bias_mps": (0.003, -0.002)}), t, xyz, rpy, vw, vb, g)
    np.testing.assert_allclose(dr.xyz[-1, :2] - xyz[-1, :2], np.array([0.003, -0.002]) * 3600.0, rtol=1e-9)
    # Depth: drift + tide; roll/pitch noise.
    dr = simulate_dr(DrConfig(**{**_QUIET, "depth_drift_m_per_h": 0.1, "attitude_noise_deg": 0.05}),
                     t, xyz, rpy, vw, vb, g)
    assert xyz[-1, 2] - dr.xyz[-1, 2] == pytest.approx(0.1)
    assert np.degrees(dr.rpy[1:, 0]).std() == pytest.approx(0.05, rel=0.05)
    # Disabled: DR == GT.
    dr = simulate_dr(DrConfig(enabled=False), t, xyz, rpy, vw, vb, g)
    np.testing.assert_array_equal(dr.xyz, xyz)


def test_dr_errors_that_are_not_constant_follow_their_model():
    """The compass deviation rotates the course by dev * sin(course + phase), so opposite headings get different
    errors; the current error's integral is the closed form of a vector turning once per period."""
    g = np.random.default_rng(0)
    for heading in (0.7, 0.7 + math.pi):
        t, xyz, rpy, vw, vb = _straight(heading=heading)
        dr = simulate_dr(DrConfig(**{**_QUIET, "heading_deviation_deg": 1.2, "heading_deviation_phase_deg": 40.0}),
                         t, xyz, rpy, vw, vb, g)
        dp, gp = dr.xyz[-1, :2] - dr.xyz[0, :2], xyz[-1, :2] - xyz[0, :2]
        ang = math.degrees(math.atan2(gp[0] * dp[1] - gp[1] * dp[0], gp @ dp))
        assert ang == pytest.approx(1.2 * math.sin(heading + math.radians(40.0)), abs=1e-6)
    t, xyz, rpy, vw, vb = _straight()
    A, P, phi = 0.02, 2.0 * 3600.0, math.radians(-30.0)
    dr = simulate_dr(DrConfig(**{**_QUIET, "current_error_mps": A, "current_period_h": 2.0, "current_phase_deg": -30.0}),
                     t, xyz, rpy, vw, vb, g)
    w = 2 * math.pi / P
    want = A / w * np.column_stack([np.sin(w * t + phi) - math.sin(phi), math.cos(phi) - np.cos(w * t + phi)])
    np.testing.assert_allclose(dr.xyz[:, :2] - xyz[:, :2], want, atol=2e-5 * A * P)
    np.testing.assert_allclose(DrConfig().heading_deviation_deg, 0.0)  # off by default: the presets unchanged
    assert DrConfig().current_error_mps == 0.0


def test_mission_dr_matches_configured_heading_bias_on_survey_lines():
    cfg = apply_overrides(get_preset("tiny"), {**MINI, "dr": {**_QUIET, "heading_bias_deg": 2.0,
                                                               "velocity_scale_error": 0.01}})
    m = simulate_mission(cfg, 3)
    sel = np.flatnonzero(m.line_ids == 0)  # first straight line
    a, b = m.gt_ping_poses[sel[0]], m.gt_ping_poses[sel[-1]]
    Td = interpolate_poses(m.dr, m.ping_stamps_ns[[sel[0], sel[-1]]])
    gp, dp = (b - a)[:2, 3], (Td[1] - Td[0])[:2, 3]
    assert math.degrees(math.atan2(gp[0] * dp[1] - gp[1] * dp[0], gp @ dp)) == pytest.approx(2.0, abs=0.02)
    assert np.linalg.norm(dp) / np.linalg.norm(gp) == pytest.approx(1.01, abs=5e-4)
    # Reported heading has no random walk configured: DR yaw = GT yaw.
    np.testing.assert_allclose(geo.R_to_rpy(m.dr.poses[-1, :3, :3])[2], geo.R_to_rpy(m.gt.poses[-1, :3, :3])[2],
                               atol=1e-9)


def test_bag_contents(tiny, tiny_bag):
    m, _ = tiny
    with BagReader(tiny_bag) as r:
        assert r.topics == {PING_TOPIC: "sensor_msgs/msg/PointCloud2", GT_TOPIC: "nav_msgs/msg/Odometry",
                            DR_TOPIC: "nav_msgs/msg/Odometry", TF_STATIC_TOPIC: "tf2_msgs/msg/TFMessage"}
        assert r.message_count(PING_TOPIC) == len(m.pings)
        assert r.message_count(GT_TOPIC) == r.message_count(DR_TOPIC) == len(m.gt)
        assert r.message_count(TF_STATIC_TOPIC) == 1
        last: dict = {}
        header_stamps: dict = {t: [] for t in (PING_TOPIC, GT_TOPIC, DR_TOPIC)}
        checked = 0
        for bm in r.messages([PING_TOPIC, GT_TOPIC, DR_TOPIC, TF_STATIC_TOPIC]):
            assert bm.stamp_ns > last.get(bm.topic, -1)
            last[bm.topic] = bm.stamp_ns
            if bm.topic == TF_STATIC_TOPIC:
                (tf,) = bm.msg.transforms
                assert (tf.header.frame_id, tf.child_frame_id) == ("base_link", "mbes_link")
                np.testing.assert_allclose(M.T_from_transform_msg(tf.transform), m.T_base_sonar, atol=1e-9)
                continue
            st = M.stamp_ns(bm.msg.header.stamp)
            assert st == bm.stamp_ns
            header_stamps[bm.topic].append(st)
            if bm.topic == PING_TOPIC and bm.index in (0, 1000):
                msg = bm.msg
                assert msg.header.frame_id == "mbes_link"
                assert [(f.name, f.datatype) for f in msg.fields] == [("x", FLOAT32), ("y", FLOAT32),
                                                                       ("z", FLOAT32), ("intensity", FLOAT32)]
                xyzi = read_fields(msg, ("x", "y", "z", "intensity"))
                np.testing.assert_array_equal(xyzi[:, :3].astype(np.float32), m.pings[bm.index].points)
                np.testing.assert_array_equal(xyzi[:, 3].astype(np.float32), m.intensities[bm.index])
                checked += 1
            elif bm.topic in (GT_TOPIC, DR_TOPIC) and bm.index % 4000 == 0:
                traj = m.gt if bm.topic == GT_TOPIC else m.dr
                assert (bm.msg.header.frame_id, bm.msg.child_frame_id) == ("odom", "base_link")
                np.testing.assert_allclose(M.T_from_pose_msg(bm.msg.pose.pose), traj.poses[bm.index], atol=1e-9)
                checked += 1
        assert checked >= 4
        np.testing.assert_array_equal(header_stamps[PING_TOPIC], m.ping_stamps_ns)
        np.testing.assert_array_equal(header_stamps[GT_TOPIC], m.gt.stamps_ns)
    js, png = sidecar_paths(tiny_bag)
    meta = json.loads(js.read_text())
    for key in ("preset", "seed", "terrain", "survey", "mbes", "dr_drift", "revisit", "config"):
        assert key in meta
    assert meta["config"]["mbes"]["num_beams"] == 256 and meta["mbes"]["num_pings"] == len(m.pings)
    for key in ("final_position_error_m", "max_position_error_m", "final_heading_error_deg", "distance_m"):
        assert meta["dr_drift"][key] >= 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_odometry_template_serialisation_equals_rosbags(tiny):
    m, _ = tiny
    k = [0, 17, len(m.dr) - 1]
    raw = odometry_cdr_batch(m.dr.stamps_ns[k], m.dr.poses[k], m.dr_twist[k])
    ts = typestore()
    for row, i in zip(raw, k):
        ref = ts.serialize_cdr(M.odometry(int(m.dr.stamps_ns[i]), m.dr.poses[i], v_body=m.dr_twist[i]),
                               "nav_msgs/msg/Odometry")
        assert len(row) == len(ref)
        a = ts.deserialize_cdr(row.tobytes(), "nav_msgs/msg/Odometry")
        b = ts.deserialize_cdr(bytes(ref), "nav_msgs/msg/Odometry")
        assert M.stamp_ns(a.header.stamp) == M.stamp_ns(b.header.stamp) == int(m.dr.stamps_ns[i])
        assert (a.header.frame_id, a.child_frame_id) == (b.header.frame_id, b.child_frame_id)
        np.testing.assert_allclose(M.T_from_pose_msg(a.pose.pose), M.T_from_pose_msg(b.pose.pose), atol=1e-14)
        lin = a.twist.twist.linear
        np.testing.assert_array_equal([lin.x, lin.y, lin.z], m.dr_twist[i])
        np.testing.assert_array_equal(a.pose.covariance, b.pose.covariance)


def test_cli_simulate_writes_sqlite3_bag_with_config_and_terrain_mix(tmp_path, capsys):
    from bathy_lc_ros.cli import main

    yml = tmp_path / "over.yaml"
    yml.write_text("survey:\n  num_lines: 2\n  line_length_m: 200\nmbes:\n  num_beams: 32\n  intensity: false\n")
    out = tmp_path / "bag"
    rc = main(["simulate", "--preset", "tiny", "--seed", "5", "--output", str(out), "--config", str(yml),
               "--terrain", "plain", "--storage", "sqlite3", "--no-progress", "--no-figure"])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    meta = json.loads(sidecar_paths(out)[0].read_text())
    assert meta["terrain"]["families"] == {"plain": 1.0} and meta["config"]["survey"]["num_lines"] == 2
    with BagReader(out) as r:
        assert r.message_count(PING_TOPIC) == meta["mbes"]["num_pings"] > 100
        msg = next(r.messages([PING_TOPIC])).msg
        assert [f.name for f in msg.fields] == ["x", "y", "z"]
    # User mistakes: one line, exit code 2.
    assert main(["simulate", "--output", str(out)]) == 2  # exists
    assert main(["simulate", "--output", str(tmp_path / "b2"), "--terrain", "lava"]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("survey:\n  speed_mps: 9\n")
    assert main(["simulate", "--output", str(tmp_path / "b3"), "--config", str(bad)]) == 2
    assert "survey.speed_mps" in capsys.readouterr().err


def test_presets_and_overrides():
    assert {"tiny", "demo", "paper"} <= set(PRESETS)
    for cfg in PRESETS.values():
        assert 1.5 <= cfg.survey.speed_mps <= 2.5 and 40 <= cfg.survey.altitude_m <= 100
        assert 256 <= cfg.mbes.num_beams <= 512 and 120 <= cfg.mbes.swath_deg <= 140
    assert parse_terrain_mix("fractal, lineations:0.5") == {"families": ["fractal", "lineations"],
                                                             "weights": [1.0, 0.5]}
    with pytest.raises(ConfigError):
        apply_overrides(get_preset("tiny"), {"survey": {"bogus": 1}})
    with pytest.raises(ConfigError):
        get_preset("huge")
    with pytest.raises(ConfigError, match="depth_m"):
        simulate_mission(apply_overrides(get_preset("tiny"), {**MINI, "survey": {**MINI["survey"], "mode": "depth",
                                                                              "depth_m": 590.0}}), 0)
