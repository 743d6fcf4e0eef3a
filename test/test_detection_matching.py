"""Keypoint selection, mutual-NN descriptor matching (vs its naive twin) and the depth gate."""
import numpy as np
import pytest

from bathy_lc_ros.detection.matching import (absolute_depths, match_features, mutual_nn, mutual_nn_naive,
                                             select_keypoints, weight_threshold)
from bathy_lc_ros.geometry import make_T, rot_z
from bathy_lc_ros.types import SubmapFeatures


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("cross_check", [True, False])
def test_mutual_nn_matches_naive_twin(seed, cross_check):
    rng = np.random.default_rng(seed)
    ns, nt, w = rng.integers(1, 60), rng.integers(1, 60), 8
    a = unit(rng.normal(size=(ns, w)))
    b = unit(rng.normal(size=(nt, w)))
    k = min(ns, nt) // 2  # plant near-duplicates so some pairs pass a tight threshold
    b[:k] = unit(a[:k] + rng.normal(0, 0.02, (k, w)))
    for thr in (0.1, 0.8, 10.0):
        fast, slow = mutual_nn(a, b, thr, cross_check), mutual_nn_naive(a, b, thr, cross_check)
        assert np.array_equal(fast.source_idx, slow.source_idx)
        assert np.array_equal(fast.target_idx, slow.target_idx)
        assert np.allclose(fast.distances, slow.distances, atol=1e-6)
        assert np.all(np.diff(fast.distances) >= 0) and np.all(fast.distances <= thr)


def test_mutual_nn_cross_check_and_empty():
    a = np.array([[0.0, 0.0], [0.1, 0.0]])
    b = np.array([[0.05, 0.0], [5.0, 5.0]])
    m = mutual_nn(a, b, 10.0)  # both sources' NN is target 0, whose NN is source 0 (tie → first)
    assert m.source_idx.tolist() == [0] and m.target_idx.tolist() == [0]
    assert mutual_nn(a, b, 10.0, cross_check=False).num_matches == 2
    assert mutual_nn(np.zeros((0, 2)), b, 1.0).num_matches == 0
    with pytest.raises(ValueError):
        mutual_nn(a, np.zeros((3, 5)), 1.0)


def test_weight_threshold_and_selection():
    ws, wt = np.arange(10.0), np.arange(10.0) + 5
    thr = weight_threshold(ws, wt, 0.7)
    assert thr == pytest.approx(np.quantile(ws, 0.7))  # the lower of the two quantiles
    assert select_keypoints(ws, thr).tolist() == [7, 8, 9]
    with pytest.raises(ValueError):
        weight_threshold(ws, wt, 1.5)


def test_absolute_depths():
    T = make_T(rot_z(0.3), [10.0, 5.0, -2.0])  # base_link 2 m under the surface
    kp = np.array([[0.0, 0.0, -50.0], [3.0, 4.0, -40.0]])
    assert np.allclose(absolute_depths(kp, T), [52.0, 42.0])


def _features(kp, desc, w=None):
    k = len(kp)
    return SubmapFeatures(np.asarray(kp, np.float32), np.ones(k, np.float32) if w is None else w,
                          np.asarray(desc, np.float32))


def test_match_features_depth_gate_and_indices():
    rng = np.random.default_rng(0)
    k, W = 40, 32
    desc = unit(rng.normal(size=(k, W)))
    kp = np.c_[rng.uniform(-50, 50, (k, 2)), rng.uniform(-70, -50, k)]
    w = rng.uniform(0, 1, k).astype(np.float32)
    src = _features(kp, desc, w)
    perm = rng.permutation(k)  # target holds the same keypoints, shuffled, with tiny descriptor noise
    kp_t = kp[perm].copy()
    kp_t[:5, 2] += 3.0  # five of them 3 m shallower in absolute depth: must be gated out
    tgt = _features(kp_t, unit(desc[perm] + rng.normal(0, 0.005, (k, W))), w[perm])
    T = np.eye(4)
    m = match_features(src, tgt, T, T, weight_quantile=0.7, descriptor_threshold=0.1, depth_gate_m=2.0)
    thr = weight_threshold(w, w[perm], 0.7)
    selected, moved = {int(i) for i in np.flatnonzero(w >= thr)}, {int(perm[j]) for j in range(5)}
    assert set(m.source_idx.tolist()) == selected - moved
    assert np.array_equal(perm[m.target_idx], m.source_idx)  # indices refer to the full keypoint arrays
    assert np.all(np.diff(m.distances) >= 0)
    # The gate uses each submap's pose: lower the target frame by 3 m and only the moved five pass...
    m2 = match_features(src, tgt, T, make_T(t=[0, 0, -3.0]), 0.7, 0.1, 2.0)
    assert set(m2.source_idx.tolist()) == selected & moved
    # ...and a zero threshold keeps nothing.
    assert match_features(src, tgt, T, T, 0.7, 0.0, 2.0).num_matches == 0


def test_match_features_validates():
    good = _features(np.zeros((5, 3)), unit(np.ones((5, 4))))
    bad = good._replace(weights=np.ones(4, np.float32))
    with pytest.raises(ValueError, match="weights"):
        match_features(good, bad, np.eye(4), np.eye(4))
    nan = good._replace(descriptors=np.full((5, 4), np.nan, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        match_features(nan, good, np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="widths"):
        match_features(good, _features(np.zeros((5, 3)), unit(np.ones((5, 3)))), np.eye(4), np.eye(4))
