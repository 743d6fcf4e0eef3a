"""evaluation/rigid_truth.py against a brute-force reference: both submaps of one set of seabed points (exact
correspondences by construction), each placed by a DR that drifts sideways within its window (a current)."""
import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.detection.registration import svd_align
from bathy_lc_ros.evaluation.rigid_truth import rigid_truth
from bathy_lc_ros.types import Submap, Trajectory

SEC = 10**9


def tracks(current: float):
    """GT and DR of two opposite 200 m lines 20 m apart, one ping per metre; DR drifts ``current`` m sideways (world
    y) per metre travelled, from a constant offset."""
    n = 201
    xy = np.r_[np.c_[np.arange(n), np.zeros(n)], np.c_[200.0 - np.arange(n), np.full(n, 20.0)]]
    yaw = np.r_[np.zeros(n), np.full(n, np.pi)]
    stamps = np.r_[np.arange(n), 1000 + np.arange(n)].astype(np.int64) * SEC
    gt = np.stack([geo.make_T(geo.rot_z(a), [x, y, 0.0]) for (x, y), a in zip(xy, yaw)])
    travelled = np.arange(2 * n, dtype=float)
    dr = gt.copy()
    dr[:, 0, 3] += 10.0
    dr[:, 1, 3] += -5.0 + current * travelled
    return Trajectory(stamps, gt), Trajectory(stamps, dr)


def submaps(gt: Trajectory, dr: Trajectory):
    """Target (first line) and source (second) of the same grid of seabed points, each point in each submap seen
    by the ping nearest it and placed by that ping's DR; and the grid ids they share (all)."""
    gx, gy = np.meshgrid(np.arange(0.0, 201.0, 2.0), np.arange(-40.0, 61.0, 2.0))
    W = np.c_[gx.ravel(), gy.ravel(), 0.5 * np.sin(gx.ravel() / 7.0) - 30.0]
    out = []
    for i, lo in enumerate((0, 201)):
        k = lo + np.abs(W[:, 0][:, None] - gt.poses[lo:lo + 201, 0, 3][None, :]).argmin(axis=1)  # across-track swath
        c = lo + 100
        T_sub_world = geo.inv(dr.poses[c]) @ dr.poses[k] @ np.linalg.inv(gt.poses[k])
        P = np.einsum("nij,nj->ni", T_sub_world[:, :3, :3], W) + T_sub_world[:, :3, 3]
        out.append(Submap(i, int(gt.stamps_ns[c]), dr.poses[c], int(gt.stamps_ns[lo]), int(gt.stamps_ns[lo + 200]),
                          P.astype(np.float64)))
    return out


@pytest.mark.parametrize("current", [0.0, 0.05])
def test_rigid_truth_is_the_best_rigid_fit_of_the_same_seabed_points(current):
    gt, dr = tracks(current)
    target, source = submaps(gt, dr)
    reference = svd_align(source.points, target.points)  # exact correspondences: the same grid points
    r = rigid_truth(source, target, dr, gt)
    err_m, err_deg = geo.pose_error(r.T_target_source, reference)
    assert err_m < 0.05 and err_deg < 0.05, (err_m, err_deg)
    anchors = geo.inv(gt.poses[100]) @ gt.poses[301]  # the centre pings' true relative pose
    off = geo.pose_error(anchors, reference)[0]
    if current == 0:
        assert off < 1e-6  # DR off by a constant: the clouds are exact, rigid truth = anchor truth
    else:
        assert off > 0.5, off  # a current bends each cloud: the best rigid fit is off the anchors' pose
    assert r.num_points > 0.9 * len(source.points)


def test_rigid_truth_without_a_true_overlap_or_dr_in_the_window_is_a_clear_error():
    gt, dr = tracks(0.0)
    target, source = submaps(gt, dr)
    far = Submap(1, source.stamp_ns, source.T_odom_submap, source.first_ping_stamp_ns, source.last_ping_stamp_ns,
                 source.points + np.array([0.0, 500.0, 0.0]))
    far_dr = Trajectory(dr.stamps_ns, dr.poses.copy())
    far_dr.poses[201:, 1, 3] += 500.0
    with pytest.raises(ValueError, match="no overlap"):
        rigid_truth(far, target, far_dr, gt)
    empty = Submap(2, 0, np.eye(4), 5000 * SEC, 5001 * SEC, source.points)
    with pytest.raises(ValueError, match="fewer than 2 DR poses"):
        rigid_truth(empty, target, dr, gt)
