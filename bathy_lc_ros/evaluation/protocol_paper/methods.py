"""The evaluated methods (ours, bow, fpfh, dr, dr_gicp, pss): per-cloud features, a pair decision (a score and
an operating point), a coarse registration (GICP follows in the runner, the same for all)."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from ...config.evaluation import EvaluationConfig
from ...detection.matching import absolute_depths, match_features, mutual_nn
from ...detection.registration import coarse_align, svd_align
from ...types import Submap, SubmapFeatures
from ..metrics import cosine_similarity
from .pairs import Cloud, Pair


@dataclass
class Detection:
    score: float
    accepted: bool
    data: Any = None


class Method:
    """One evaluated method: per-cloud features (cached), a pair score/decision, a coarse registration."""

    name = "method"
    detects = True
    score_name = "score"
    threshold = float("nan")  # the operating point: detected when score >= threshold

    def features(self, cloud: Cloud) -> Any:
        return None

    def detect(self, s: Cloud, t: Cloud, fs, ft, pair: Pair) -> Detection:
        raise NotImplementedError

    def coarse(self, s: Cloud, t: Cloud, fs, ft, pair: Pair, det: Detection) -> tuple[np.ndarray | None, str]:
        raise NotImplementedError

    verifies = False  # verify() gives the online detector's verdict on a detected pair

    def verify(self, s: Cloud, t: Cloud, fs, ft, pair: Pair, det: Detection):
        """The detection/verify.py Verdict of a detected pair (only where ``verifies``)."""
        raise NotImplementedError


class PairVerification:
    """The online detector's verification of one pair (detection/verify.py PairVerifier) under the drift model's
    covariance over the DR travel between the two centres; the target's fit surface built once per cloud."""

    def __init__(self, cfg: EvaluationConfig, try_dr_prior: bool | None = None):
        from ...detection.verify import PairVerifier
        from ...verification.drift import DriftModel

        det = cfg.pipeline.detection
        if try_dr_prior is not None:
            det = replace(det, verification=replace(det.verification, try_dr_prior=try_dr_prior))
        self.verifier = PairVerifier(det, drift=cfg.pipeline.drift)
        self.drift = DriftModel(cfg.pipeline.drift)
        self._surfaces: dict[int, Any] = {}

    def surface(self, cloud: Cloud):
        from ...verification.surface import build_surface

        if cloud.id not in self._surfaces:
            self._surfaces[cloud.id] = build_surface(np.asarray(cloud.submap.points, dtype=float))
        return self._surfaces[cloud.id]

    def __call__(self, s: Cloud, t: Cloud, matches, n_matches: int, fs=None, ft=None):
        """``matches`` of the learned features ``fs`` / ``ft`` (None: GICP from DR alone)."""
        C_dr = self.drift.segment_covariance(abs(s.submap.travelled_m - t.submap.travelled_m))
        S, T = (s.submap, t.submap) if matches is None else (replace(s.submap, features=fs),
                                                              replace(t.submap, features=ft))
        return self.verifier.verify(S, T, matches, n_matches, C_dr, self.surface(t))


class DrMethod(Method):
    """DR alone: a loop closure when the DR centres lie within the detector's base search radius (score: minus
    the DR centre distance); no registration (its GICP column is GICP started from DR)."""

    name, score_name = "dr", "-DR centre distance (m)"

    def __init__(self, cfg: EvaluationConfig):
        self.radius = cfg.pipeline.detection.candidates.search_radius_base_m

    @property
    def threshold(self) -> float:
        return -self.radius

    def detect(self, s, t, fs, ft, pair):
        return Detection(-float(pair.dr_distance_m), pair.dr_distance_m <= self.radius)

    def coarse(self, s, t, fs, ft, pair, det):
        return pair.T_prior, "dr"


class DrGicpMethod(Method):
    """DR + GICP, no front-end: the detector's verification (detection/verify.py PairVerifier, no learned matches,
    so its only hypothesis is GICP from the DR relative pose) decides; the DR covariance is the drift model's over
    the DR travel between the two centres. Score: verified (1) + 0.999 x the best hypothesis' overlapping
    fraction of source points (ranks the rejected pairs for the PR curve); operating point 1."""

    name, score_name = "dr_gicp", "verified + overlap fraction"
    threshold = 1.0
    verifies = True

    def __init__(self, cfg: EvaluationConfig):
        self.verification = PairVerification(cfg, try_dr_prior=True)

    def features(self, cloud):
        return self.verification.surface(cloud)

    def detect(self, s, t, fs, ft, pair):
        v = self.verification(s, t, None, 0)
        n_fit = max(len(s.submap.points[::2]), 1)
        q = max((h.fit.overlap for h in v.hypotheses), default=0) / n_fit
        ok = v.status == "closure"
        return Detection(float(ok) + 0.999 * min(q, 1.0), ok, v)

    def coarse(self, s, t, fs, ft, pair, det):
        return pair.T_prior, "dr"

    def verify(self, s, t, fs, ft, pair, det):
        return det.data  # detection is the verification


class PssMethod(Method):
    """Jung et al. (RA-L 2025) point cloud structural similarity of the DR-placed clouds (baselines/pss.py); no
    registration of its own (GICP from DR follows)."""

    name, score_name = "pss", "structural similarity (0-6)"

    def __init__(self, cfg: EvaluationConfig):
        from ..baselines.pss import crop_half_width

        self.cfg = cfg.pss
        self.threshold = float(cfg.pss.threshold)
        self.half = crop_half_width(cfg.pss, cfg.pipeline.submaps.radius_m)

    def features(self, cloud):
        from ..baselines.pss import feature_maps

        return feature_maps(cloud.submap.points, self.cfg.num_neighbors, self.cfg.normal_neighbors)

    def detect(self, s, t, fs, ft, pair):
        from ..baselines.pss import pss_score

        r = pss_score(ft, fs, pair.T_prior, self.half, self.cfg.min_points)
        return Detection(r.score, r.score >= self.threshold, r)

    def coarse(self, s, t, fs, ft, pair, det):
        return pair.T_prior, "dr"


class OursMethod(Method):
    """The learned front-end: embed each cloud once, match with the detector's settings, RANSAC + SVD."""

    name, score_name = "ours", "matches"
    verifies = True

    def __init__(self, embed: Callable[[Submap], SubmapFeatures], cfg: EvaluationConfig):
        self.embed = embed
        self.det = cfg.pipeline.detection
        self.threshold = float(self.det.matching.min_matches)
        self.verification = PairVerification(cfg)

    def features(self, cloud):
        f = self.embed(cloud.submap)
        return f if isinstance(f, SubmapFeatures) else SubmapFeatures(*f)

    def detect(self, s, t, fs, ft, pair):
        mc = self.det.matching
        m = match_features(fs, ft, s.submap.T_odom_submap, t.submap.T_odom_submap, mc.weight_quantile,
                           mc.descriptor_threshold, mc.depth_gate_m, mc.cross_check)
        return Detection(float(m.num_matches), m.num_matches >= mc.min_matches, m)

    def coarse(self, s, t, fs, ft, pair, det):
        m = det.data
        if m.num_matches < 3:
            return None, "too_few_matches"
        Ps, Pt = fs.keypoints[m.source_idx].astype(float), ft.keypoints[m.target_idx].astype(float)
        rng = np.random.default_rng([self.det.seed, s.id, t.id])
        c = coarse_align(Ps, Pt, self.det.registration, rng)
        if c.T_target_source is not None:
            return c.T_target_source, "ransac_svd"
        k = min(self.det.registration.svd_max_matches, len(Ps))  # the paper's plain SVD on the best matches
        return svd_align(Ps[:k], Pt[:k]), "svd_fallback"

    def verify(self, s, t, fs, ft, pair, det):
        return self.verification(s, t, det.data, int(det.data.num_matches), fs, ft)


class BowMethod(Method):
    """Suresh et al. (2020): Harris 3D + SHOT, BoW cosine similarity; SHOT mutual-NN matches for registration."""

    name, score_name = "bow", "cosine similarity"

    def __init__(self, vocabulary, threshold: float, cfg: EvaluationConfig):
        self.voc, self.threshold, self.cfg = vocabulary, float(threshold), cfg

    def features(self, cloud):
        from ..baselines.bow import cloud_features

        f = cloud_features(cloud.submap.points, self.cfg.harris, self.cfg.shot, up_axis(cloud.submap))
        return f, self.voc.histogram(f.descriptors)

    def detect(self, s, t, fs, ft, pair):
        sim = cosine_similarity(fs[1], ft[1])
        return Detection(sim, sim >= self.threshold)

    def coarse(self, s, t, fs, ft, pair, det):
        bc, reg = self.cfg.bow, self.cfg.pipeline.detection.registration
        a, b = fs[0], ft[0]
        m = mutual_nn(a.descriptors, b.descriptors, bc.descriptor_max_distance, True)
        Ps, Pt = a.keypoints[m.source_idx].astype(float), b.keypoints[m.target_idx].astype(float)
        dz = np.abs(absolute_depths(Ps, s.submap.T_odom_submap) - absolute_depths(Pt, t.submap.T_odom_submap))
        Ps, Pt = Ps[dz <= bc.depth_gate_m], Pt[dz <= bc.depth_gate_m]
        if len(Ps) < bc.min_matches_for_registration:
            return None, "too_few_matches"
        rng = np.random.default_rng([bc.seed, s.id, t.id])
        c = coarse_align(Ps, Pt, replace(reg, ransac_iterations=bc.ransac_iterations), rng)
        return (c.T_target_source, "ransac_svd") if c.T_target_source is not None else (None, "ransac_failed")


class FpfhMethod(Method):
    name, score_name = "fpfh", "RANSAC inlier matches"

    def __init__(self, cfg: EvaluationConfig):
        self.cfg = cfg.fpfh
        self.threshold = float(cfg.fpfh.min_inliers)

    def features(self, cloud):
        from ..baselines.fpfh import fpfh_features

        return fpfh_features(cloud.submap.points, self.cfg, up_axis(cloud.submap))

    def detect(self, s, t, fs, ft, pair):
        from ..baselines.fpfh import fpfh_register

        r = fpfh_register(fs, ft, self.cfg, pair.T_prior)
        return Detection(float(r.num_inliers), r.num_inliers >= self.cfg.min_inliers, r)

    def coarse(self, s, t, fs, ft, pair, det):
        T = det.data.T_target_source
        return (T, "ransac") if T is not None else (None, "ransac_failed")


def up_axis(sm: Submap) -> np.ndarray:
    """The odom up axis in the submap frame."""
    return np.asarray(sm.T_odom_submap)[2, :3]


def make_methods(names, cfg: EvaluationConfig, embed=None, vocabulary=None, bow_threshold: float | None = None
                 ) -> list[Method]:
    out: list[Method] = []
    for n in names:
        if n == "dr":
            out.append(DrMethod(cfg))
        elif n == "dr_gicp":
            out.append(DrGicpMethod(cfg))
        elif n == "pss":
            out.append(PssMethod(cfg))
        elif n == "ours":
            if embed is None:
                raise ValueError("method 'ours' needs an embed callable (network weights)")
            out.append(OursMethod(embed, cfg))
        elif n == "bow":
            if vocabulary is None:
                raise ValueError("method 'bow' needs a vocabulary trained on training missions")
            thr = bow_threshold if bow_threshold is not None else (cfg.bow.similarity_threshold or 0.5)
            out.append(BowMethod(vocabulary, thr, cfg))
        elif n == "fpfh":
            out.append(FpfhMethod(cfg))
        else:
            from ...config.evaluation import METHODS
            raise ValueError(f"unknown method {n!r}; choose from {', '.join(METHODS)}")
    return out
