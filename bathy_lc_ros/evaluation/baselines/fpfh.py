"""FPFH + RANSAC baseline (open3d): FPFH features (Rusu et al. 2009) of both clouds, global RANSAC on mutual
feature matches (``registration_ransac_based_on_feature_matching``), then the evaluation's common GICP.

The loop-closure score is the number of mutual FPFH matches that are inliers of the RANSAC transform (within
``max_correspondence_distance_m``), the analogue of "number of matches" for our method.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ...geometry import transform_points


class FpfhFeatures(NamedTuple):
    points: np.ndarray  # (N, 3) cloud frame (after optional voxel downsampling)
    features: np.ndarray  # (N, 33)
    o3d_cloud: object  # open3d.geometry.PointCloud with normals
    o3d_feature: object  # open3d.pipelines.registration.Feature


class FpfhResult(NamedTuple):
    T_target_source: np.ndarray | None  # (4, 4); None when RANSAC found nothing
    num_inliers: int  # mutual feature matches within the inlier distance under T
    num_matches: int  # mutual feature matches
    fitness: float  # open3d fitness (source points with a target point within the distance)


def fpfh_features(points, cfg, up=(0.0, 0.0, 1.0)) -> FpfhFeatures:
    """FPFH of a cloud (N, 3) with the settings of a :class:`~bathy_lc_ros.config.evaluation.FpfhConfig`."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    if cfg.voxel_m > 0:
        pc = pc.voxel_down_sample(cfg.voxel_m)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_m, max_nn=cfg.normal_max_nn))
    pc.orient_normals_to_align_with_direction(np.asarray(up, dtype=float))
    feat = reg.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.feature_radius_m,
                                                                            max_nn=cfg.feature_max_nn))
    return FpfhFeatures(np.asarray(pc.points), np.asarray(feat.data).T.copy(), pc, feat)


def mutual_feature_matches(fs: np.ndarray, ft: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours in feature space → (source idx, target idx)."""
    if len(fs) == 0 or len(ft) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    _, j = cKDTree(ft).query(fs)
    _, i_back = cKDTree(fs).query(ft)
    i = np.arange(len(fs))
    keep = i_back[j] == i
    return i[keep].astype(np.int64), j[keep].astype(np.int64)


def fpfh_register(src: FpfhFeatures, tgt: FpfhFeatures, cfg, T_prior: np.ndarray | None = None) -> FpfhResult:
    """RANSAC registration of two FPFH-featured clouds → T_target_source (composed with ``T_prior`` if given)."""
    import copy

    import open3d as o3d

    reg = o3d.pipelines.registration
    T0 = np.eye(4) if T_prior is None or not cfg.use_dr_prior else np.asarray(T_prior, dtype=float)
    source = copy.deepcopy(src.o3d_cloud).transform(T0)  # features are rigid-invariant; normals rotate along
    o3d.utility.random.seed(int(cfg.seed))
    checkers = [reg.CorrespondenceCheckerBasedOnDistance(cfg.max_correspondence_distance_m)]
    if cfg.edge_length_ratio > 0:
        checkers.insert(0, reg.CorrespondenceCheckerBasedOnEdgeLength(cfg.edge_length_ratio))
    res = reg.registration_ransac_based_on_feature_matching(
        source, tgt.o3d_cloud, src.o3d_feature, tgt.o3d_feature, cfg.mutual_filter,
        cfg.max_correspondence_distance_m, reg.TransformationEstimationPointToPoint(False), 3, checkers,
        reg.RANSACConvergenceCriteria(cfg.ransac_max_iterations, cfg.ransac_confidence))
    i, j = mutual_feature_matches(src.features, tgt.features)
    T_corr = np.asarray(res.transformation)
    if len(res.correspondence_set) == 0 or not np.all(np.isfinite(T_corr)):
        return FpfhResult(None, 0, len(i), 0.0)
    T = T_corr @ T0
    r = np.linalg.norm(transform_points(T, src.points[i]) - tgt.points[j], axis=1) if len(i) else np.zeros(0)
    return FpfhResult(T, int(np.sum(r <= cfg.max_correspondence_distance_m)), int(len(i)), float(res.fitness))
