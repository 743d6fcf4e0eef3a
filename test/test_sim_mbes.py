"""MBES model: ray casting on known surfaces, swath geometry, noise/dropout/outlier statistics, ping timing."""
import dataclasses
import math

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.sim import MbesConfig
from bathy_lc_ros.sim.mbes import (MbesSimulator, T_base_sonar, beam_angles, beam_directions, ping_interval,
                                   raycast)
from bathy_lc_ros.sim.survey import poses_from_state
from bathy_lc_ros.sim.terrain import Terrain

EXT = (-600.0, 600.0, -600.0, 600.0)


def _plane(a=0.0, b=0.0, z0=-500.0, res=1.0):
    return Terrain.from_function(lambda x, y: z0 + a * x + b * y, EXT, resolution=res)


def _fan(n=64, half_deg=65.0):
    th = np.radians(np.linspace(-half_deg, half_deg, n))
    return th, np.column_stack([np.zeros(n), -np.sin(th), -np.cos(th)])


def test_raycast_on_a_flat_plane_is_exact():
    t = _plane()
    th, d = _fan()
    o = np.tile([3.0, -7.0, -450.0], (len(d), 1))
    r = raycast(t, o, d, max_range=1000.0)
    np.testing.assert_allclose(r, 50.0 / np.cos(th), rtol=1e-9, atol=1e-6)
    p = o + r[:, None] * d
    np.testing.assert_allclose(p[:, 2], -500.0, atol=1e-6)


@pytest.mark.parametrize("a,b", [(0.15, -0.1), (-0.3, 0.2)])
def test_raycast_on_a_known_slope_lands_on_the_surface(a, b, rng):
    t = _plane(a, b, res=0.8)
    n = 2000
    o = np.column_stack([rng.uniform(-100, 100, n), rng.uniform(-100, 100, n), np.zeros(n)])
    o[:, 2] = -500.0 + a * o[:, 0] + b * o[:, 1] + rng.uniform(40, 100, n)
    th = rng.uniform(-math.radians(55), math.radians(55), n)  # steep enough to meet the slope inside the grid
    yaw = rng.uniform(-np.pi, np.pi, n)
    d = np.column_stack([np.sin(yaw) * np.sin(th), -np.cos(yaw) * np.sin(th), -np.cos(th)])
    r = raycast(t, o, d, max_range=2000.0)
    assert np.all(np.isfinite(r))
    p = o + r[:, None] * d
    # Heights are stored as float32 (~3e-5 m quantisation at 500 m depth): that is the noise-free tolerance.
    np.testing.assert_allclose(p[:, 2], -500.0 + a * p[:, 0] + b * p[:, 1], atol=1e-4)
    # Analytic ray-plane intersection.
    nrm = np.array([-a, -b, 1.0])
    r_true = -((o @ nrm) + 500.0) / (d @ nrm)
    np.testing.assert_allclose(r, r_true, atol=5e-4)


def test_raycast_finds_the_first_crossing_and_reports_no_return():
    # A 10 m high, 4 m wide wall at x = 30 in front of a flat seabed: a forward-looking ray must stop at it.
    f = lambda x, y: -500.0 + 10.0 * (np.abs(x - 30.0) < 2.0)  # noqa: E731
    t = Terrain.from_function(f, EXT, resolution=0.5)
    o = np.array([[0.0, 0.0, -492.0]])
    d = np.array([[math.cos(math.radians(-10)), 0.0, math.sin(math.radians(-10))]])
    r = raycast(t, o, d, max_range=500.0)
    p = o + r[:, None] * d
    assert 27.0 < p[0, 0] < 29.5 and p[0, 2] > -492.0 - 30 * math.tan(math.radians(10)) - 0.1
    # Beyond the maximum range / leaving the grid: NaN.
    assert np.isnan(raycast(t, o, d * 0 + [[0.0, 0.0, -1.0]], max_range=5.0))[0]
    up = np.array([[0.3, 0.0, -0.0001]]) / np.linalg.norm([0.3, 0.0, -0.0001])
    assert np.isnan(raycast(_plane(), np.array([[0.0, 0.0, -450.0]]), up, max_range=5000.0))[0]


def _sim(cfg, terrain, noise, seed=0):
    return MbesSimulator(cfg, terrain, np.random.default_rng(seed), noise=noise)


@pytest.mark.parametrize("alt", [40.0, 70.0, 100.0])
def test_swath_width_matches_altitude_on_flat_terrain(alt):
    cfg = MbesConfig(num_beams=256, swath_deg=130.0, lever_arm_m=(0.0, 0.0, 0.0))
    sim = _sim(cfg, _plane(), noise=False)
    xyz = np.array([[0.0, 0.0, -500.0 + alt]] * 3)
    pts, _, ranges = sim.ping_batch(poses_from_state(xyz, np.zeros((3, 3))))
    assert all(len(p) == 256 for p in pts) and np.all(np.isfinite(ranges))
    width = pts[0][:, 1].max() - pts[0][:, 1].min()
    assert width == pytest.approx(2 * alt * math.tan(math.radians(65)), rel=1e-6)
    # Points are in the sonar frame: depth below the sonar = altitude; port beams first (y > 0).
    np.testing.assert_allclose(pts[0][:, 2], -alt, atol=1e-3)
    assert pts[0][0, 1] > 0 > pts[0][-1, 1]
    assert pts[0].dtype == np.float32


def test_points_in_sonar_frame_georeference_onto_a_slope_with_attitude_and_lever_arm():
    a, b = 0.1, -0.05
    t = _plane(a, b)
    cfg = MbesConfig(num_beams=128, swath_deg=120.0, lever_arm_m=(1.0, 0.2, -0.5), mount_rpy_deg=(0.5, -1.0, 0.3))
    sim = _sim(cfg, t, noise=False)
    xyz = np.array([[10.0, 20.0, -500.0 + 60.0], [50.0, -30.0, -500.0 + 45.0]])
    rpy = np.radians([[1.0, -0.8, 30.0], [-1.5, 2.0, 200.0]])
    T_wb = poses_from_state(xyz, rpy)
    pts, _, _ = sim.ping_batch(T_wb)
    for T, p in zip(T_wb, pts):
        w = geo.transform_points(T @ T_base_sonar(cfg), p.astype(float))
        np.testing.assert_allclose(w[:, 2], -500.0 + a * w[:, 0] + b * w[:, 1], atol=2e-3)  # float32 points


def test_noise_grows_with_range_and_incidence_and_outliers_dropouts_are_as_configured():
    cfg = MbesConfig(num_beams=256, swath_deg=130.0, lever_arm_m=(0.0, 0.0, 0.0), outlier_prob=0.0,
                     dropout_prob=0.0, outer_dropout_prob=0.0, range_noise_m=0.05, range_noise_frac=0.002)
    t = _plane()
    P = 300
    xyz = np.column_stack([np.zeros(P), np.zeros(P), np.full(P, -440.0)])
    T = poses_from_state(xyz, np.zeros((P, 3)))
    pts, _, _ = _sim(cfg, t, noise=True).ping_batch(T)
    P3 = np.stack(pts)  # (P, B, 3): nothing dropped
    th = beam_angles(cfg)
    err = np.linalg.norm(P3, axis=2) - 60.0 / np.cos(th)[None, :]  # range error (flat seabed 60 m below)
    nadir = err[:, 118:138].std()
    outer = err[:, :20].std()
    assert abs(err.mean()) < 0.02  # unbiased
    assert nadir == pytest.approx(0.05 + 0.002 * 60, rel=0.15)
    sin2 = np.sin(th[:20]) ** 2  # flat seabed: incidence angle = beam angle
    expect = np.sqrt(np.mean((0.05 + 0.002 * 60 / np.cos(th[:20]) * (1 + 2.0 * sin2)) ** 2))
    assert outer == pytest.approx(expect, rel=0.1) and outer > 3 * nadir
    # Dropouts and ~1 % outliers.
    cfg2 = dataclasses.replace(cfg, outlier_prob=0.01, dropout_prob=0.05, outer_dropout_prob=0.2)
    pts2, inten, _ = _sim(cfg2, t, noise=True, seed=1).ping_batch(T)
    n = sum(len(p) for p in pts2)
    th = np.abs(beam_angles(cfg2)) / math.radians(65)
    expect_kept = P * np.sum(1 - (0.05 + 0.2 * th ** 4))
    assert n == pytest.approx(expect_kept, rel=0.02)
    allz = np.concatenate([p[:, 2] for p in pts2]) + 60.0
    assert np.mean(np.abs(allz) > 5.0) == pytest.approx(0.01, abs=0.004)
    # Intensity: one per point, brighter at nadir than at the outer beams (Lambertian-like).
    assert all(len(i) == len(p) for i, p in zip(inten, pts2))
    i0 = np.stack(_sim(cfg, t, noise=True).ping_batch(T)[1])
    assert i0[:, 118:138].mean() > i0[:, :10].mean() + 5.0


def test_beam_fan_extrinsic_and_ping_rate():
    cfg = MbesConfig(num_beams=400, swath_deg=130.0)
    d = beam_directions(cfg)
    assert d.shape == (400, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0) and np.all(d[:, 2] < 0)
    T = T_base_sonar(cfg)
    assert geo.is_rigid(T) and np.allclose(T[:3, 3], [1.0, 0.0, -0.5])
    # Ping period: two-way travel time of the outer beam + overhead.
    r_outer = 75.0 / math.cos(math.radians(65))
    assert ping_interval(np.array([r_outer]), cfg)[0] == pytest.approx(2 * r_outer / 1480.0 + 0.05)
