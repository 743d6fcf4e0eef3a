"""Loop-closure detection core (ROS-free, torch-free): candidates, matching, registration, consistency."""
from .candidates import CentreIndex, brute_force_query
from .consistency import Consistency, consistency_rms
from .detector import CandidateOutcome, DetectorStats, LoopClosureDetector
from .matching import (Matches, absolute_depths, match_features, mutual_nn, mutual_nn_naive, select_keypoints,
                       weight_threshold)
from .registration import (CoarseAlignment, RansacResult, Registration, coarse_align, gicp_align,
                           hessian_covariance, ransac_align, svd_align)

__all__ = [
    "CentreIndex", "brute_force_query", "Consistency", "consistency_rms", "CandidateOutcome", "DetectorStats",
    "LoopClosureDetector", "Matches", "absolute_depths", "match_features", "mutual_nn", "mutual_nn_naive",
    "select_keypoints", "weight_threshold", "CoarseAlignment", "RansacResult", "Registration", "coarse_align",
    "gicp_align", "hessian_covariance", "ransac_align", "svd_align",
]
