"""Submap builder geometry against a hand-made survey (straight line over a known seabed) and a DR buffer."""
import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.submaps import SubmapConfig
from bathy_lc_ros.ingest.odometry import OdometryBuffer
from bathy_lc_ros.ingest.submaps import SubmapBuilder


def seabed(x, y):
    return -300.0 + 5.0 * np.sin(x / 40.0) + 3.0 * np.cos(y / 25.0)


def straight_survey(n_pings=400, speed=2.0, yaw=0.6, beams=200, half_swath=80.0):
    """Vehicle at 50 m altitude heading `yaw`, one ping per second; beams hit the seabed exactly."""
    d = np.array([np.cos(yaw), np.sin(yaw)])
    left = np.array([-d[1], d[0]])
    T_base_sonar = geo.make_T(geo.rpy_to_R(np.pi, 0, 0), [1.0, 0.0, -0.5])  # sonar z down
    for k in range(n_pings):
        xy = d * speed * k
        T_odom_base = geo.make_T(geo.rot_z(yaw), [xy[0], xy[1], seabed(*xy) + 50.0])
        across = np.linspace(-half_swath, half_swath, beams)
        pxy = xy[None] + across[:, None] * left[None]
        world = np.column_stack([pxy, seabed(pxy[:, 0], pxy[:, 1])])
        sonar = geo.transform_points(geo.inv(T_odom_base @ T_base_sonar), world)
        yield k * 10**9, sonar, T_odom_base, T_base_sonar


def build(cfg, **kw):
    builder, out = None, []
    for stamp, pts, T, T_bs in straight_survey(**kw):
        builder = builder or SubmapBuilder(cfg, T_base_sonar=T_bs)
        sm = builder.add_ping(stamp, pts, T)
        out += [sm] if sm is not None else []
    return builder, out + builder.flush()


def test_submap_geometry_radius_count_and_frame():
    cfg = SubmapConfig(spacing_m=100.0, num_points=2048, presample_points=6000, min_points=2048)
    builder, submaps = build(cfg)
    # 800 m of travel, a centre every 100 m: centres at 0, 100, ..., 700 (the first lacks its back half).
    assert [s.id for s in submaps] == list(range(len(submaps)))
    assert len(submaps) == 8
    for sm in submaps:
        assert sm.points.shape == (2048, 3) and sm.points.dtype == np.float32
        world = geo.transform_points(sm.T_odom_submap, sm.points.astype(float))
        r = np.linalg.norm(world[:, :2] - sm.T_odom_submap[:2, 3], axis=1)
        assert r.max() <= 100.0 + 1e-3
        # points expressed in the submap frame lie on the true seabed once mapped back
        np.testing.assert_allclose(world[:, 2], seabed(world[:, 0], world[:, 1]), atol=1e-3)
        assert sm.first_ping_stamp_ns <= sm.stamp_ns <= sm.last_ping_stamp_ns
        assert (sm.last_ping_stamp_ns - sm.stamp_ns) / 1e9 <= 100.0 / 2.0 + 1.0  # window 100 m at 2 m/s
    assert np.diff([s.stamp_ns for s in submaps]).min() == 50 * 10**9  # 100 m at 2 m/s
    # an interior submap covers a full disc: its points reach close to the radius in all directions
    mid = submaps[3]
    ang = np.arctan2(mid.points[:, 1], mid.points[:, 0])
    assert np.histogram(ang, bins=8, range=(-np.pi, np.pi))[0].min() > 50
    assert builder.pings_seen == 400


def test_too_few_points_gives_no_submap_and_is_recorded(caplog):
    cfg = SubmapConfig(spacing_m=100.0, num_points=512, presample_points=1000, min_points=50_000)
    with caplog.at_level("INFO"):
        builder, submaps = build(cfg, n_pings=120)
    assert submaps == [] and len(builder.skipped) >= 2
    assert "min_points" in caplog.text


def test_bad_pings_are_rejected_with_clear_errors():
    b = SubmapBuilder(SubmapConfig())
    b.add_ping(10, np.zeros((5, 3)), np.eye(4))
    with pytest.raises(ValueError, match="not after the previous ping"):
        b.add_ping(10, np.zeros((5, 3)), np.eye(4))
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        b.add_ping(20, np.zeros((5, 2)), np.eye(4))
    with pytest.raises(ValueError, match="rigid"):
        b.add_ping(30, np.zeros((5, 3)), np.full((4, 4), np.nan))


def test_odometry_buffer_interpolates_and_tolerates_disorder():
    buf = OdometryBuffer(max_gap_ns=10**9)
    T0 = geo.make_T(geo.rot_z(0.0), [0, 0, -100])
    T1 = geo.make_T(geo.rot_z(0.2), [2, 0, -100])
    buf.add(10**9, T1)
    buf.add(0, T0)  # arrives late
    mid = buf.pose_at(5 * 10**8)
    np.testing.assert_allclose(mid[:3, 3], [1, 0, -100])
    assert geo.R_to_rpy(mid[:3, :3])[2] == pytest.approx(0.1)
    assert buf.pose_at(2 * 10**9) is None and buf.pose_at(-1) is None
    buf.add(5 * 10**9, T1)
    assert buf.pose_at(3 * 10**9) is None  # inside a 4 s gap > max_gap
    with pytest.raises(ValueError, match="rigid"):
        buf.add(6 * 10**9, np.zeros((4, 4)))


def test_spike_filter_removes_planted_outliers_and_keeps_sloped_seabed(rng):
    from bathy_lc_ros.ingest.submaps import spike_mask
    xy = rng.uniform(-100, 100, size=(16000, 2))
    z = seabed(xy[:, 0], xy[:, 1]) + 0.5 * xy[:, 0]  # a 27 deg slope plus relief
    P = np.column_stack([xy, z])
    bad = rng.choice(len(P), 160, replace=False)
    P[bad, 2] += rng.choice([-1, 1], 160) * rng.uniform(10, 40, 160)
    keep = spike_mask(P, 12, 3.0, 4.0)
    assert not keep[bad].any()
    good = np.setdiff1d(np.arange(len(P)), bad)
    assert keep[good].mean() > 0.995


def test_grid_sample_is_even_like_fps_and_exact_in_count(rng):
    from scipy.spatial import cKDTree

    from bathy_lc_ros.ingest.submaps import farthest_point_sample, grid_sample
    # MBES-like density: a dense nadir strip plus sparse outer beams
    P = np.concatenate([np.column_stack([rng.uniform(-100, 100, 9000), rng.normal(0, 15, 9000)]),
                        rng.uniform(-100, 100, (4000, 2))])
    P = np.column_stack([P, seabed(P[:, 0], P[:, 1])])
    n = 4096
    idx = grid_sample(P, n, np.random.default_rng(0))
    assert len(idx) == n and len(np.unique(idx)) == n and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(idx, grid_sample(P, n, np.random.default_rng(0)))  # seeded
    rnd = np.random.default_rng(0).choice(len(P), n, replace=False)
    fps = farthest_point_sample(P, n)

    def spacing(i):  # nearest-neighbour spacing: 5th percentile, and coverage: 95th percentile gap
        S = P[i]
        return (np.percentile(cKDTree(S).query(S, k=2)[0][:, 1], 5),
                np.percentile(cKDTree(S).query(P)[0], 95))
    (g5, gcov), (r5, rcov), (f5, fcov) = spacing(idx), spacing(rnd), spacing(fps)
    assert g5 > 1.5 * r5 and gcov < 0.85 * rcov  # much more even than random ...
    assert g5 > 0.5 * f5 and gcov < 1.15 * fcov  # ... and close to FPS
    assert len(grid_sample(P[:100], 200, np.random.default_rng(0))) == 100  # fewer points than asked: all


def test_the_cell_count_matches_np_unique_on_dense_and_sparse_keys(rng):
    from bathy_lc_ros.ingest.submaps import _cell_keys, _count_cells
    xy = rng.uniform(0, 200, (16384, 2))
    for c in (0.05, 0.7, 1.5, 9.0, 500.0):  # 0.05 m: sparse keys (np.unique); the others: the occupancy array
        key = _cell_keys(xy, c)[0]
        assert _count_cells(key) == len(np.unique(key))
    assert _count_cells(np.array([3, 3, 3])) == 1 and _count_cells(np.array([0, 10**9])) == 2


def test_grid_mean_averages_the_noise_down_and_outvotes_spikes(rng):
    from bathy_lc_ros.ingest.submaps import grid_mean, grid_sample
    xy = rng.uniform(-100, 100, (60000, 2))
    truth = seabed(xy[:, 0], xy[:, 1])
    P = np.column_stack([xy, truth + rng.normal(0, 0.2, len(xy))])  # 0.2 m range noise, ~7 points per cell
    spikes = rng.choice(len(P), 300, replace=False)
    P[spikes, 2] += 25.0
    n = 8192
    G = grid_mean(P, n, np.random.default_rng(0))
    assert G.shape == (n, 3)
    np.testing.assert_array_equal(G, grid_mean(P, n, np.random.default_rng(0)))  # seeded
    err_mean = G[:, 2] - seabed(G[:, 0], G[:, 1])
    picked = P[grid_sample(P, n, np.random.default_rng(0))]
    err_pick = picked[:, 2] - seabed(picked[:, 0], picked[:, 1])
    assert np.std(err_mean) < 0.6 * np.std(err_pick[np.abs(err_pick) < 5])  # noise averaged down
    assert np.abs(err_mean).max() < 5.0 * 0.2 + 0.5  # no spike survives its cell
    # the cells tile the data evenly: every point lies within ~2 cell sizes of a cell point
    from scipy.spatial import cKDTree
    cell = np.sqrt(200.0 * 200.0 / n)
    assert np.percentile(cKDTree(G[:, :2]).query(P[:, :2])[0], 99) < 2.0 * cell
    small = P[:100]
    np.testing.assert_array_equal(grid_mean(small, 200, np.random.default_rng(0)), small)  # fewer: all


def test_sounding_noise_reads_the_sonar_noise_not_the_relief(rng):
    from bathy_lc_ros.ingest.submaps import sounding_noise
    xy = rng.uniform(-100, 100, (120000, 2))
    for sigma in (0.05, 0.15, 0.4):
        P = np.column_stack([xy, seabed(xy[:, 0], xy[:, 1]) + rng.normal(0, sigma, len(xy))])
        if sigma < 0.1:  # the relief's slopes (up to 17 %) over the ~1 m between the soundings it compares
            assert 0.05 <= sounding_noise(P) < 0.075
        else:
            assert sounding_noise(P) == pytest.approx(sigma, rel=0.1)
    tilted = np.column_stack([xy, 0.1 * xy[:, 0] + rng.normal(0, 0.15, len(xy))])  # a 10 % slope adds little
    assert sounding_noise(tilted) == pytest.approx(0.15, rel=0.15)
    assert np.isnan(sounding_noise(tilted[:150]))  # too few soundings to tell


def test_grid_mean_averages_just_enough_soundings_for_the_noise_asked(rng):
    """mean_noise_m: a quiet sonar gets the plain grid (bit for bit), a noisy one the averaged surface, its
    noise brought down to about the asked level, not further."""
    from bathy_lc_ros.ingest.submaps import downsample
    xy = rng.uniform(-100, 100, (120000, 2))
    truth = seabed(xy[:, 0], xy[:, 1])
    auto = SubmapConfig(downsample="grid_mean", mean_noise_m=0.15)
    quiet = np.column_stack([xy, truth + rng.normal(0, 0.15, len(xy))])
    np.testing.assert_array_equal(downsample(quiet, auto, np.random.default_rng(1)),
                                  downsample(quiet, SubmapConfig(downsample="grid"), np.random.default_rng(1)))
    noisy = np.column_stack([xy, truth + rng.normal(0, 0.45, len(xy))])  # k = 9 soundings per cell
    G = downsample(noisy, auto, np.random.default_rng(1))
    assert len(G) == auto.num_points
    err = G[:, 2] - seabed(G[:, 0], G[:, 1])
    assert 0.1 < np.std(err) < 0.2  # ~0.15 m (0.45 m raw)
    every = downsample(noisy, SubmapConfig(downsample="grid_mean", presample_points=10**8, mean_noise_m=0.0),
                       np.random.default_rng(1))
    assert np.std(every[:, 2] - seabed(every[:, 0], every[:, 1])) < 0.8 * np.std(err)  # all 15 a cell: further


def test_odometry_buffer_from_trajectory_matches_add():
    stamps = np.arange(5) * 10**9
    poses = np.stack([geo.make_T(geo.rot_z(0.1 * i), [i, 2.0 * i, 0]) for i in range(5)])
    a = OdometryBuffer.from_trajectory(stamps, poses, max_age_ns=2**62)
    b = OdometryBuffer(max_age_ns=2**62)
    for s, T in zip(stamps, poses):
        b.add(int(s), T)
    for q in (0, 1_500_000_000, 4 * 10**9, 5 * 10**9):
        pa, pb = a.pose_at(q), b.pose_at(q)
        assert (pa is None and pb is None) or np.allclose(pa, pb)
    with pytest.raises(ValueError, match="strictly increasing"):
        OdometryBuffer.from_trajectory(stamps[::-1], poses)


def test_a_sparse_sonar_still_gives_submaps_with_every_point_kept():
    """60 beams a ping: ~5 200 raw points within a cylinder, fewer than the 8192 the network takes but more than
    the default min_points: the submaps are built and keep all their points (the network resamples them); only
    the first centre, with half a window behind it (~2 600 points), is skipped."""
    cfg = SubmapConfig(spacing_m=100.0)
    builder, submaps = build(cfg, beams=60)
    assert len(submaps) == 7 and [n for _, n in builder.skipped] == [2650]
    interior = submaps[:-1]
    assert all(cfg.min_points <= len(s.points) < cfg.num_points for s in interior)
    world = geo.transform_points(interior[0].T_odom_submap, interior[0].points.astype(float))
    np.testing.assert_allclose(world[:, 2], seabed(world[:, 0], world[:, 1]), atol=1e-3)
