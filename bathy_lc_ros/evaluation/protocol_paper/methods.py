"""The evaluated methods (ours, bow, fpfh, dr): per-cloud features, a pair decision, a coarse registration."""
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

    def features(self, cloud: Cloud) -> Any:
        return None

    def detect(self, s: Cloud, t: Cloud, fs, ft, pair: Pair) -> Detection:
        raise NotImplementedError

    def coarse(self, s: Cloud, t: Cloud, fs, ft, pair: Pair, det: Detection) -> tuple[np.ndarray | None, str]:
        raise NotImplementedError


class DrMethod(Method):
    name, detects, score_name = "dr", False, "-"

    def detect(self, s, t, fs, ft, pair):
        return Detection(float("nan"), False)

    def coarse(self, s, t, fs, ft, pair, det):
        return pair.T_prior, "dr"


class OursMethod(Method):
    """The learned front-end: embed each cloud once, match with the detector's settings, RANSAC + SVD."""

    name, score_name = "ours", "matches"

    def __init__(self, embed: Callable[[Submap], SubmapFeatures], cfg: EvaluationConfig):
        self.embed = embed
        self.det = cfg.pipeline.detection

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
            out.append(DrMethod())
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
            raise ValueError(f"unknown method {n!r}; choose from ours, bow, fpfh, dr")
    return out
