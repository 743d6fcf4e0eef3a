"""Core data types shared by the pipeline stages. Stamps are integer nanoseconds; poses 4x4 (T_<to>_<from>)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


@dataclass
class Ping:
    """One MBES ping: beam returns in the sonar frame (or odom frame when georeferenced)."""

    stamp_ns: int
    points: np.ndarray  # (B, 3) float, sonar frame
    frame_id: str = "mbes_link"


@dataclass
class Trajectory:
    """A time series of poses T_odom_base (DR) or T_world_base (ground truth)."""

    stamps_ns: np.ndarray  # (K,) int64, strictly increasing
    poses: np.ndarray  # (K, 4, 4)

    def __len__(self) -> int:
        return len(self.stamps_ns)


@dataclass
class Submap:
    """Cylindrical submap; ``points`` are in the submap frame = DR pose of base_link at the centre ping."""

    id: int
    stamp_ns: int  # centre-ping stamp
    T_odom_submap: np.ndarray  # (4, 4)
    first_ping_stamp_ns: int
    last_ping_stamp_ns: int
    points: np.ndarray  # (N, 3) float32, submap frame
    travelled_m: float = 0.0  # DR distance travelled at the centre ping (drives the search radius)
    features: "SubmapFeatures | None" = field(default=None, repr=False)  # cached embedding


class SubmapFeatures(NamedTuple):
    """Network output cached with a submap (computed once)."""

    keypoints: np.ndarray  # (K, 3) float32, submap frame
    weights: np.ndarray  # (K,) float32, keypoint saliency
    descriptors: np.ndarray  # (K, W) float32, L2-normalised


@dataclass
class LoopClosure:
    """A relative-pose constraint between an earlier (target) and a newer (source) submap."""

    source_id: int
    target_id: int
    source_stamp_ns: int
    target_stamp_ns: int
    T_target_source: np.ndarray  # (4, 4) after fine registration
    covariance: np.ndarray  # (6, 6), order x y z rotX rotY rotZ
    num_matches: int
    consistency_rms_before: float
    consistency_rms_after: float
    T_target_source_coarse: np.ndarray | None = None  # after SVD/RANSAC, before GICP
    target_map: str = ""  # "": the target is a submap of this mission; else the prior map it belongs to
    # the along-track (shear rad, stretch) DR put into both submaps (verification/refine.py): a measurement of the
    # DR course bias and scale error, with its (2, 2) covariance; None when not measured (or not usable)
    distortion: np.ndarray | None = None
    distortion_covariance: np.ndarray | None = None
