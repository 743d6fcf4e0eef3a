"""Suresh et al. (2020) place recognition baseline: Harris 3D keypoints + SHOT descriptors, a k-means vocabulary
trained on separate TRAINING missions (never the evaluation mission), one word histogram (bag of words) per
cloud, cosine similarity between histograms. SHOT correspondences (mutual nearest neighbours) serve the
registration (RANSAC + SVD, then GICP), as in Tan et al. (2023).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..metrics import cosine_similarity
from .harris3d import harris3d_from_config
from .shot import shot_from_config


class CloudFeatures(NamedTuple):
    """Harris 3D keypoints with their SHOT descriptors (invalid descriptors removed)."""

    keypoints: np.ndarray  # (K, 3) cloud frame
    descriptors: np.ndarray  # (K, 352) unit norm
    responses: np.ndarray  # (K,) Harris responses


def cloud_features(points, harris_cfg, shot_cfg, up=(0.0, 0.0, 1.0)) -> CloudFeatures:
    """Harris 3D + SHOT on one cloud (N, 3) (e.g. a submap in its own frame, z up)."""
    from . import estimate_normals

    P = np.asarray(points, dtype=float)
    tree = cKDTree(P)
    normals = estimate_normals(P, shot_cfg.normal_neighbors, up, tree)
    kp = harris3d_from_config(P, harris_cfg, up)
    sd = shot_from_config(P, P[kp.indices], shot_cfg, normals, up)
    ok = sd.valid
    return CloudFeatures(P[kp.indices][ok], sd.descriptors[ok], kp.responses[ok])


def kmeans(X: np.ndarray, k: int, iterations: int = 50, seed: int = 0) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding → centres (k, D). Empty clusters are re-seeded at far points."""
    X = np.asarray(X, dtype=float)
    n = len(X)
    if n == 0:
        raise ValueError("k-means needs at least one descriptor")
    k = int(min(k, n))
    rng = np.random.default_rng(seed)
    C = np.empty((k, X.shape[1]))
    C[0] = X[rng.integers(n)]
    d2 = np.sum((X - C[0]) ** 2, axis=1)
    for i in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        C[i] = X[rng.choice(n, p=p)]
        d2 = np.minimum(d2, np.sum((X - C[i]) ** 2, axis=1))
    labels = None
    for _ in range(iterations):
        _, new = cKDTree(C).query(X)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(C)
        np.add.at(sums, labels, X)
        empty = counts == 0
        C[~empty] = sums[~empty] / counts[~empty, None]
        if empty.any():
            far = np.argsort(-np.sum((X - C[labels]) ** 2, axis=1))[: int(empty.sum())]
            C[empty] = X[far]
    return C


@dataclass
class Vocabulary:
    """k-means words over SHOT descriptors, with optional idf weights."""

    words: np.ndarray  # (k, 352)
    idf: np.ndarray | None = None  # (k,)
    info: dict = field(default_factory=dict)  # training missions, descriptor count, ...

    @property
    def size(self) -> int:
        return len(self.words)

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        if len(descriptors) == 0:
            return np.zeros(0, np.int64)
        _, w = cKDTree(self.words).query(np.asarray(descriptors, dtype=float))
        return w.astype(np.int64)

    def histogram(self, descriptors: np.ndarray) -> np.ndarray:
        """Word histogram (k,) of one cloud's descriptors (term frequencies, idf-weighted if trained so)."""
        h = np.bincount(self.assign(descriptors), minlength=self.size).astype(float)
        if h.sum() > 0:
            h /= h.sum()
        return h * self.idf if self.idf is not None else h

    def similarity(self, desc_a: np.ndarray, desc_b: np.ndarray) -> float:
        return cosine_similarity(self.histogram(desc_a), self.histogram(desc_b))

    def save(self, path: str | Path) -> Path:
        import json

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, words=self.words, idf=self.idf if self.idf is not None else np.zeros(0),
                 info=np.array(json.dumps(self.info)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Vocabulary":
        import json

        with np.load(Path(path), allow_pickle=False) as z:
            idf = z["idf"]
            return cls(z["words"], idf if idf.size else None, json.loads(str(z["info"])))


def train_vocabulary(descriptor_sets: list[np.ndarray], size: int = 64, iterations: int = 50, seed: int = 0,
                     tfidf: bool = False, info: dict | None = None) -> Vocabulary:
    """k-means vocabulary from the SHOT descriptors of the training clouds (one array per cloud)."""
    sets = [np.asarray(d, dtype=float).reshape(-1, 352) for d in descriptor_sets]
    X = np.concatenate(sets) if sets else np.zeros((0, 352))
    words = kmeans(X, size, iterations, seed)
    voc = Vocabulary(words, None, dict(info or {}, num_descriptors=int(len(X)), num_clouds=len(sets)))
    if tfidf:
        df = np.zeros(voc.size)
        for d in sets:
            df[np.unique(voc.assign(d))] += 1
        voc.idf = np.log((1 + len(sets)) / (1 + df)) + 1.0
    return voc


def calibrate_threshold(similarities, labels) -> float:
    """The similarity threshold that maximises balanced accuracy on labelled (training) pairs; 0.5 if unlabelled."""
    s = np.asarray(similarities, dtype=float)
    y = np.asarray(labels, dtype=bool)
    if not y.any() or y.all():
        return 0.5
    best, thr = -1.0, 0.5
    for t in np.unique(s):
        pred = s >= t
        bal = 0.5 * (np.mean(pred[y]) + np.mean(~pred[~y]))
        if bal > best:
            best, thr = bal, float(t)
    return thr
