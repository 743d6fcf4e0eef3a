"""Baselines on simple shapes: Harris 3D (apex, corner), SHOT (rigid invariance, plane vs sphere), BoW, FPFH."""
import math

import numpy as np
import pytest

from bathy_lc_ros.config.evaluation import FpfhConfig, HarrisConfig, ShotConfig
from bathy_lc_ros.evaluation.baselines import estimate_normals
from bathy_lc_ros.evaluation.baselines.bow import (Vocabulary, calibrate_threshold, cloud_features, kmeans,
                                                   train_vocabulary)
from bathy_lc_ros.evaluation.baselines.harris3d import harris3d_keypoints
from bathy_lc_ros.evaluation.baselines.shot import DIM, shot_descriptors
from bathy_lc_ros.geometry import make_T, pose_error, rpy_to_R, transform_points


def terrain(rng, n=5000, half=40.0):
    xy = rng.uniform(-half, half, (n, 2))
    z = 2 * np.sin(xy[:, 0] / 7) + 1.5 * np.cos(xy[:, 1] / 5 + 0.3) + 0.5 * np.sin((xy[:, 0] + xy[:, 1]) / 3)
    return np.c_[xy, z]


def cube_surface(rng, n_face=700, size=10.0):
    """Points on the six faces of a closed cube [0, size]^3 (no open boundaries)."""
    faces = []
    for axis in range(3):
        for v in (0.0, size):
            faces.append(np.insert(rng.uniform(0, size, (n_face, 2)), axis, v, axis=1))
    return np.concatenate(faces)


# ---------------------------------------------------------------- Harris 3D

def test_harris_finds_bump_apex():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-30, 30, (4000, 2))
    apex = np.array([5.0, -4.0])
    z = 3 * np.exp(-np.sum((xy - apex) ** 2, axis=1) / (2 * 5.0**2)) + rng.normal(0, 0.01, len(xy))
    kp = harris3d_keypoints(np.c_[xy, z], max_keypoints=5)
    assert len(kp.indices) >= 1 and np.all(np.diff(kp.responses) <= 0)
    assert np.linalg.norm(xy[kp.indices[0]] - apex) < 1.5
    flat = np.c_[rng.uniform(-20, 20, (2000, 2)), np.zeros(2000)]
    hf = harris3d_keypoints(flat)
    assert np.abs(hf.all_responses).max() < 1e-9 and len(hf.indices) == 0  # a plane has no interest point


@pytest.mark.parametrize("method", ["sipiran", "normals"])
def test_harris_finds_cube_corners(method):
    P = cube_surface(np.random.default_rng(1))
    V = np.array([[x, y, z] for x in (0, 10) for y in (0, 10) for z in (0, 10)], dtype=float)
    kp = harris3d_keypoints(P, method=method, max_keypoints=8, nms_radius=3.0)
    d = np.linalg.norm(P[kp.indices][:, None] - V[None], axis=2)
    assert len(kp.indices) == 8 and d.min(axis=1).max() < 1.5  # the 8 strongest are the 8 vertices
    assert len(set(d.argmin(axis=1).tolist())) == 8
    with pytest.raises(ValueError):
        harris3d_keypoints(P, method="nope")


# ---------------------------------------------------------------- SHOT

def test_shot_unit_norm_and_rigid_invariance():
    rng = np.random.default_rng(2)
    P = terrain(rng)
    kp = P[rng.choice(len(P), 40, replace=False)]
    kp = kp[np.all(np.abs(kp[:, :2]) < 25, axis=1)]
    d = shot_descriptors(P, kp, radius=10.0)
    assert d.descriptors.shape == (len(kp), DIM) == (len(kp), 352) and d.valid.all()
    assert np.linalg.norm(d.descriptors, axis=1) == pytest.approx(np.ones(len(kp)))
    R, t = rpy_to_R(0.7, -0.4, 2.0), np.array([100.0, -50.0, 20.0])
    d2 = shot_descriptors(P @ R.T + t, kp @ R.T + t, radius=10.0, up=R @ [0, 0, 1])  # normals rotate along
    assert np.abs(d.descriptors - d2.descriptors).max() < 1e-6
    assert np.abs(np.abs(np.einsum("kij,kij->k", d.frames @ R.T, d2.frames)) - 3).max() < 1e-6  # LRF rotates along
    # different places give different signatures
    assert np.linalg.norm(d.descriptors[0] - d.descriptors[1]) > 0.1


def test_shot_plane_differs_from_sphere():
    rng = np.random.default_rng(3)
    plane = np.c_[rng.uniform(-20, 20, (4000, 2)), np.zeros(4000)]
    u = rng.normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    sphere = 8.0 * u[u[:, 2] > 0]
    dp = shot_descriptors(plane, [[0, 0, 0]], radius=6.0).descriptors[0]
    ds = shot_descriptors(sphere, [[0, 0, 8.0]], radius=6.0).descriptors[0]
    assert np.linalg.norm(dp) == pytest.approx(1.0) and np.linalg.norm(ds) == pytest.approx(1.0)
    assert np.linalg.norm(dp - ds) > 0.5
    # a keypoint without support gets no descriptor
    far = shot_descriptors(plane, [[500, 500, 0]], radius=6.0)
    assert not far.valid[0] and np.all(far.descriptors[0] == 0)


def test_normals_point_up():
    P = terrain(np.random.default_rng(4), 2000)
    N = estimate_normals(P, 15)
    assert np.all(N[:, 2] > 0) and np.linalg.norm(N, axis=1) == pytest.approx(np.ones(len(P)))


# ---------------------------------------------------------------- BoW

def test_kmeans_vocabulary_and_histograms(tmp_path):
    rng = np.random.default_rng(5)
    centres = np.eye(352)[[0, 100, 200]]
    X = np.concatenate([c + rng.normal(0, 0.01, (50, 352)) for c in centres])
    C = kmeans(X, 3, seed=0)
    assert sorted(np.argmax(C, axis=1).tolist()) == [0, 100, 200]
    voc = train_vocabulary([X[:50], X[50:100], X[100:]], size=3, seed=0, tfidf=True)
    h = voc.histogram(X[:50])
    assert h.shape == (3,) and np.count_nonzero(h) == 1
    assert voc.similarity(X[:50], X[:50]) == pytest.approx(1.0) and voc.similarity(X[:50], X[50:100]) == 0.0
    back = Vocabulary.load(voc.save(tmp_path / "voc.npz"))
    assert np.allclose(back.words, voc.words) and np.allclose(back.idf, voc.idf)
    assert back.info["num_clouds"] == 3
    assert calibrate_threshold([0.9, 0.8, 0.3, 0.2], [True, True, False, False]) == pytest.approx(0.8)


def test_cloud_features_on_terrain():
    P = terrain(np.random.default_rng(6), 6000, 60.0)
    f = cloud_features(P, HarrisConfig(max_keypoints=50), ShotConfig(support_radius_m=10.0))
    assert 5 <= len(f.keypoints) <= 50 and f.descriptors.shape == (len(f.keypoints), 352)
    assert np.linalg.norm(f.descriptors, axis=1) == pytest.approx(np.ones(len(f.keypoints)))


# ---------------------------------------------------------------- FPFH

def test_fpfh_ransac_recovers_a_rigid_motion():
    from bathy_lc_ros.evaluation.baselines.fpfh import fpfh_features, fpfh_register

    rng = np.random.default_rng(7)
    P = terrain(rng, 2000, 50.0)
    T_true = make_T(rpy_to_R(0.0, 0.0, math.radians(25)), [12.0, -7.0, 0.5])  # target <- source
    src = transform_points(np.linalg.inv(T_true), P) + rng.normal(0, 0.02, P.shape)
    cfg = FpfhConfig(ransac_max_iterations=5000, use_dr_prior=False, feature_radius_m=8.0, normal_radius_m=4.0)
    r = fpfh_register(fpfh_features(src, cfg), fpfh_features(P, cfg), cfg)
    assert r.T_target_source is not None and r.num_inliers >= cfg.min_inliers
    dt, dr = pose_error(r.T_target_source, T_true)
    assert dt < 1.0 and dr < 2.0
