"""SVD, RANSAC and GICP registration (both backends) on synthetic matches and seabed-like clouds."""
import dataclasses
from typing import NamedTuple

import numpy as np
import pytest

from bathy_lc_ros.config.detection import RegistrationConfig
from bathy_lc_ros.detection import registration
from bathy_lc_ros.detection.registration import (coarse_align, gicp_align, hessian_covariance, ransac_align,
                                                 svd_align)
from bathy_lc_ros.geometry import inv, is_rigid, make_T, pose_error, rot_z, rpy_to_R, so3_exp, transform_points


# ---------------------------------------------------------------- synthetic seabed (shared with other tests)

def seabed(seed: int = 0, depth: float = 60.0, n_waves: int = 40):
    """A rough height field z = f(x, y) (ENU, z up, seabed at about -depth) with a red relief spectrum
    (wavelengths 15-250 m, a few metres of relief)."""
    rng = np.random.default_rng(seed)
    k = rng.uniform(2 * np.pi / 250, 2 * np.pi / 15, n_waves)
    th, ph = rng.uniform(0, 2 * np.pi, n_waves), rng.uniform(0, 2 * np.pi, n_waves)
    amp = 1.5 * (k / k.min()) ** -0.9
    kx, ky = k * np.cos(th), k * np.sin(th)

    def f(x, y):
        x, y = np.asarray(x, float)[..., None], np.asarray(y, float)[..., None]
        return -depth + np.sum(amp * np.sin(kx * x + ky * y + ph), axis=-1)

    return f


def disc_points(f, centre_xy, rng, n: int = 8192, radius: float = 100.0, noise: float = 0.05) -> np.ndarray:
    """(n, 3) world points sampled uniformly on the height field over a disc, with Gaussian z noise."""
    r, a = radius * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    x, y = centre_xy[0] + r * np.cos(a), centre_xy[1] + r * np.sin(a)
    return np.c_[x, y, f(x, y) + rng.normal(0, noise, n)]


def seabed_pair(seed: int = 0, offset_xy=(40.0, 10.0), n: int = 8192):
    """Two overlapping submaps (points in their own frames) and the true T_target_source."""
    rng = np.random.default_rng(seed + 100)
    f = seabed(seed)
    T_w_t = make_T(rpy_to_R(0.01, -0.02, 0.3), [0.0, 0.0, -20.0])
    T_w_s = make_T(rpy_to_R(-0.01, 0.015, 1.2), [offset_xy[0], offset_xy[1], -21.0])
    Pt = transform_points(inv(T_w_t), disc_points(f, (0, 0), rng, n))
    Ps = transform_points(inv(T_w_s), disc_points(f, offset_xy, rng, n))
    return Ps, Pt, inv(T_w_t) @ T_w_s


def random_T(rng, t_scale=50.0):
    return make_T(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * t_scale)


# ---------------------------------------------------------------- SVD / RANSAC

def test_svd_exact_on_noiseless_matches():
    rng = np.random.default_rng(1)
    for _ in range(5):
        T = random_T(rng)
        Ps = rng.uniform(-70, 70, (30, 3)) * [1, 1, 0.1]  # seabed-like: flat-ish spread
        T_est = svd_align(Ps, transform_points(T, Ps))
        assert is_rigid(T_est) and np.allclose(T_est, T, atol=1e-9)
    w = rng.uniform(0.5, 2, 30)
    assert np.allclose(svd_align(Ps, transform_points(T, Ps), w), T, atol=1e-9)


def test_svd_reflection_safe_and_validates():
    rng = np.random.default_rng(2)
    P = rng.normal(size=(10, 3))
    Q = P * [1, 1, -1]  # a mirror image: best proper rotation, det +1
    assert np.isclose(np.linalg.det(svd_align(P, Q)[:3, :3]), 1.0)
    with pytest.raises(ValueError):
        svd_align(P[:2], Q[:2])
    with pytest.raises(ValueError):
        svd_align(P, Q[:9])
    bad = P.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        svd_align(bad, Q)
    with pytest.raises(ValueError):
        svd_align(P, Q, weights=np.zeros(10))


def test_ransac_recovers_transform_with_30pct_wrong_matches():
    cfg = RegistrationConfig()
    rng = np.random.default_rng(3)
    for trial in range(5):
        T = make_T(rot_z(rng.uniform(-np.pi, np.pi)), rng.uniform(-60, 60, 3))
        n = 40
        Ps = np.c_[rng.uniform(-70, 70, (n, 2)), rng.normal(-60, 3, n)]
        Pt = transform_points(T, Ps) + rng.normal(0, 0.3, (n, 3))
        bad = rng.choice(n, int(0.3 * n), replace=False)
        Pt[bad] = np.c_[rng.uniform(-70, 70, (len(bad), 2)), rng.normal(-60, 3, len(bad))]
        T_est, mask = ransac_align(Ps, Pt, cfg, np.random.default_rng(trial))
        assert T_est is not None
        dt, dr = pose_error(T_est, T)
        assert dt < 0.5 and dr < 0.5
        truth = np.ones(n, bool)
        truth[bad] = False
        assert np.array_equal(mask, truth)
        c = coarse_align(Ps, Pt, cfg, np.random.default_rng(trial))
        assert c.num_inliers == n - len(bad) and pose_error(c.T_target_source, T)[0] < 0.5


def test_ransac_failure_modes():
    cfg = RegistrationConfig()
    rng = np.random.default_rng(4)
    T, mask = ransac_align(np.zeros((2, 3)), np.zeros((2, 3)), cfg, rng)  # too few matches
    assert T is None and not mask.any()
    line = np.c_[np.linspace(0, 50, 8), np.zeros(8), np.zeros(8)]  # collinear: no valid sample
    T, mask = ransac_align(line, line + 1.0, cfg, rng)
    assert T is None and mask.shape == (8,)
    Ps = rng.uniform(-70, 70, (10, 3))  # unrelated matches: no consistent triple
    T, _ = ransac_align(Ps, rng.uniform(-70, 70, (10, 3)), dataclasses.replace(cfg, ransac_min_inliers=4), rng)
    assert T is None


def test_ransac_deterministic_for_a_seed():
    cfg = RegistrationConfig(ransac_iterations=50)
    rng = np.random.default_rng(5)
    Ps = rng.uniform(-70, 70, (60, 3))
    Pt = transform_points(random_T(rng), Ps) + rng.normal(0, 0.5, (60, 3))
    a = ransac_align(Ps, Pt, cfg, np.random.default_rng(9))
    b = ransac_align(Ps, Pt, cfg, np.random.default_rng(9))
    assert np.array_equal(a.T_target_source, b.T_target_source) and np.array_equal(a.inlier_mask, b.inlier_mask)


# ---------------------------------------------------------------- GICP

@pytest.fixture(scope="module")
def pair():
    return seabed_pair()


@pytest.mark.parametrize("backend", ["small_gicp", "open3d"])
def test_gicp_recovers_5m_3deg_offset(pair, backend):
    Ps, Pt, T_true = pair
    T_init = T_true @ make_T(rot_z(np.radians(3.0)), [4.0, -3.0, 0.5])  # 5 m, 3 deg yaw off
    cfg = RegistrationConfig(backend=backend)
    reg = gicp_align(Ps, Pt, T_init, cfg)
    dt, dr = pose_error(reg.T_target_source, T_true)
    assert reg.converged and dt < 0.3 and dr < 0.3, (dt, dr)
    assert 0.5 < reg.fitness <= 1.0 and reg.num_inliers > 1000 and np.isfinite(reg.rmse)
    C = reg.covariance
    assert C.shape == (6, 6) and np.allclose(C, C.T)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    floor = np.array([cfg.cov_floor_trans_m] * 3 + [np.radians(cfg.cov_floor_rot_deg)] * 3) ** 2
    assert np.all(np.linalg.eigvalsh(C - np.diag(floor)) > -1e-12)  # C >= floor (Loewner order)
    assert np.allclose(reg.information @ C, np.eye(6), atol=1e-6)


def test_gicp_in_chunks_lands_where_one_call_does(pair):
    """The chunked run (stall detection) against its reference twin, one small_gicp call, from 8 m / 4 deg off."""
    Ps, Pt, T_true = pair
    T_init = T_true @ make_T(rot_z(np.radians(-4.0)), [-6.0, 5.0, 0.3])
    one = gicp_align(Ps, Pt, T_init, RegistrationConfig(stall_chunk_iterations=0, max_iterations=150))
    chunked = gicp_align(Ps, Pt, T_init, RegistrationConfig(stall_chunk_iterations=5))
    for reg in (one, chunked):
        dt, dr = pose_error(reg.T_target_source, T_true)
        assert reg.converged and dt < 0.3 and dr < 0.3, (dt, dr)
    dt, dr = pose_error(chunked.T_target_source, one.T_target_source)
    assert dt < 0.05 and dr < 0.05, (dt, dr)
    assert 0 < chunked.iterations <= RegistrationConfig().max_iterations


class _Step(NamedTuple):  # what _sg_align returns, as far as the chunked run reads it
    T_target_source: np.ndarray
    converged: bool
    iterations: int


@pytest.mark.parametrize("move_m, converged, iterations", [
    (0.0, True, 20),    # Levenberg-Marquardt stuck: the second chunk does not move -> settled
    (0.004, True, 20),  # a mm-level oscillation -> settled
    (0.5, False, 150),  # still creeping: all 150 iterations, not converged
])
def test_chunked_gicp_stops_once_settled(monkeypatch, move_m, converged, iterations):
    calls = []

    def fake(tgt, tree, src, T, cfg, n):
        calls.append(n)
        step = 1.0 if len(calls) == 1 else move_m  # the first chunk moves the pose into its basin
        return _Step(make_T(t=[step, 0.0, 0.0]) @ T, False, n)

    monkeypatch.setattr(registration, "_sg_align", fake)
    cfg = RegistrationConfig(stall_chunk_iterations=10, max_iterations=150)
    T, ok, n, _ = registration._sg_align_chunked(None, None, None, np.eye(4), cfg)
    assert (ok, n) == (converged, iterations) and sum(calls) == iterations and max(calls) == 10
    calls.clear()  # chunks off: one call of max_iterations, whatever it does
    cfg = dataclasses.replace(cfg, stall_chunk_iterations=0)
    T, ok, n, _ = registration._sg_align_chunked(None, None, None, np.eye(4), cfg)
    assert calls == [150] and not ok


def test_a_wide_correspondence_radius_pulls_an_edge_overlap_along_sand_wave_crests():
    """Two 100 m discs 170 m apart over sand waves whose crests run along the separation: a 5 m radius pairs the
    source's points beyond the target's edge too, and GICP from the true pose slides metres along the crests
    towards more overlap; at 2 m it stays. The per-call radius against its reference twin, a pair built with it."""
    from bathy_lc_ros.detection.registration import GicpPair
    from test_verification_registration import cloud
    waves = lambda x, y: (1.5 * np.sin(2 * np.pi * (x + 4.0 * np.sin(2 * np.pi * y / 90.0)) / 25.0)  # noqa: E731
                          + 0.15 * np.sin(x / 2.1 + y / 3.3))
    rng = np.random.default_rng(0)
    T_t, T_s = make_T(t=[0.0, 0.0, -30.0]), make_T(rot_z(0.4), [0.0, 170.0, -30.0])
    Pt, Ps = cloud(waves, rng, T_t), cloud(waves, rng, T_s)
    T_true = inv(T_t) @ T_s
    cfg = RegistrationConfig()
    assert cfg.max_correspondence_distance_m == 5.0
    p = GicpPair(Ps, Pt, cfg)
    wide, fine = p.align(T_true), p.align(T_true, 2.0)
    assert pose_error(wide.T_target_source, T_true)[0] > 3.0
    assert pose_error(fine.T_target_source, T_true)[0] < 1.0
    twin = GicpPair(Ps, Pt, dataclasses.replace(cfg, max_correspondence_distance_m=2.0)).align(T_true)
    assert np.allclose(twin.T_target_source, fine.T_target_source) and twin.num_inliers == fine.num_inliers
    with pytest.raises(ValueError, match="max_correspondence_distance_m"):
        p.align(T_true, 0.0)


def test_prepared_clouds_are_built_once_per_submap_and_register_as_a_pair_built_from_points(pair):
    """The verifier's cache: one preparation per points array however many pairs it is in, reused only for the very
    same array, least recently used evicted; a pair from prepared clouds registers exactly as GicpPair(Ps, Pt)."""
    from bathy_lc_ros.detection.registration import GicpPair, PreparedClouds

    Ps, Pt, T_true = pair
    Ps32, Pt32 = Ps.astype(np.float32), Pt.astype(np.float32)  # submaps hold float32 points
    cfg = RegistrationConfig()
    cache = PreparedClouds(cfg, size=2)
    a, b = cache.get(Ps32), cache.get(Pt32)
    assert cache.get(Ps32) is a and cache.get(Pt32) is b
    assert cache.get(Ps32.copy()) is not a  # equal values, another array: prepared anew (and a is evicted now)
    assert cache.get(Pt32) is b and cache.get(Ps32) is not a
    T0 = T_true @ make_T(rot_z(np.radians(2.0)), [1.5, -1.0, 0.2])
    direct = GicpPair(Ps32, Pt32, cfg).align(T0)
    cached = GicpPair.prepared(cache.get(Ps32), cache.get(Pt32), cfg).align(T0)
    assert np.array_equal(direct.T_target_source, cached.T_target_source)
    assert (direct.num_inliers, direct.fitness, direct.rmse) == (cached.num_inliers, cached.fitness, cached.rmse)
    assert pose_error(cached.T_target_source, T_true)[0] < 0.1
    with pytest.raises(ValueError, match="another voxel"):
        GicpPair.prepared(a, b, dataclasses.replace(cfg, voxel_m=2.0))


def test_a_lean_registration_lands_on_the_same_pose_without_its_hessian_step(pair):
    """full=False (what the verifier asks for): the same pose and verdict as the full registration, no covariance,
    the inliers of GICP's last step (one step behind the final pose: within a percent)."""
    from bathy_lc_ros.detection.registration import GicpPair

    Ps, Pt, T_true = pair
    p = GicpPair(Ps, Pt, RegistrationConfig())
    T0 = T_true @ make_T(rot_z(np.radians(3.0)), [4.0, -3.0, 0.5])
    full, lean = p.align(T0), p.align(T0, full=False)
    assert np.array_equal(full.T_target_source, lean.T_target_source) and full.converged and lean.converged
    assert lean.covariance is None and lean.information is None and np.isnan(lean.fitness)
    assert abs(lean.num_inliers - full.num_inliers) <= 0.01 * full.num_inliers
    assert pose_error(lean.T_target_source, T_true)[0] < 0.1


def test_gicp_validates_input(pair):
    Ps, Pt, T_true = pair
    with pytest.raises(ValueError):
        gicp_align(Ps[:, :2], Pt, T_true, RegistrationConfig())
    bad = Ps.copy()
    bad[5, 2] = np.nan
    with pytest.raises(ValueError):
        gicp_align(bad, Pt, T_true, RegistrationConfig())
    with pytest.raises(ValueError):
        gicp_align(Ps, Pt, np.eye(3), RegistrationConfig())


def test_hessian_covariance_order_and_floor():
    """small_gicp's H is [rx ry rz tx ty tz]; the covariance must come out [x y z rx ry rz]."""
    cfg = RegistrationConfig(cov_floor_trans_m=0.0, cov_floor_rot_deg=0.0)
    H = np.diag([1e6, 2e6, 3e6, 10.0, 20.0, 40.0])  # rotations stiff, translations soft
    C = hessian_covariance(H, error=0.5 * 3 * 100 - 0.5 * 6, num_inliers=100, cfg=cfg)  # s2 = 1
    assert np.allclose(np.diag(C), [0.1, 0.05, 0.025, 1e-6, 5e-7, 1e-6 / 3], rtol=1e-4)
    flat = np.diag([1e6, 1e6, 0.0, 0.0, 0.0, 1e4])  # unobservable x, y, yaw (flat seabed)
    C = hessian_covariance(flat, 10.0, 100, RegistrationConfig())
    assert np.all(np.isfinite(C)) and np.all(np.linalg.eigvalsh(C) > 0) and C[0, 0] > 1e3
