"""Which overlapping pairs the seabed itself lets any registration constrain: the recall ceiling of a mission.

A pair is *registrable* when, at its true relative pose, the verifier's own covariance (point-to-plane information
of the overlap, verification/information.py) passes its degeneracy test (``max_horizontal_sigma_m``,
``max_yaw_sigma_deg``): no front-end, GICP start or network can publish a closure the seabed does not constrain.
A source submap is registrable when one of its truly overlapping targets is. On a featureless plain or along a
single straight trench most overlaps are not, so a recall of 0.6 there is out of reach of every method: the
families report shows recall next to this ceiling.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config.detection import DetectionConfig
from ..detection.verify import PairVerifier
from ..types import Submap
from ..verification.surface import build_surface
from .ground_truth import GroundTruth


class Registrability(NamedTuple):
    sources: list[int]  # registrable source ids (ascending)
    tested: int  # positive sources tested
    sigmas_m: dict[int, float]  # per tested source: the smallest worst-direction horizontal sigma over its targets


def registrable_sources(submaps: list[Submap], gt: GroundTruth, overlap: dict[tuple[int, int], float],
                        positive_sources: list[int], min_overlap: float, detection: DetectionConfig,
                        max_targets: int = 4) -> Registrability:
    """Registrable sources among ``positive_sources``: for each, its ``max_targets`` most-overlapping targets
    (``overlap``: (source, target) → GT overlap fraction, those ≥ ``min_overlap``) are tested at the true pose,
    most-overlapping first, until one passes."""
    by_id = {s.id: s for s in submaps}
    verifier = PairVerifier(detection)
    surfaces: dict[int, object] = {}
    out, sig = [], {}
    for sid in positive_sources:
        s = by_id[sid]
        targets = sorted(((f, t) for (a, t), f in overlap.items() if a == sid and f >= min_overlap), reverse=True)
        best = float("inf")
        for _f, tid in targets[:max_targets]:
            t = by_id[tid]
            if tid not in surfaces:
                surfaces[tid] = build_surface(np.asarray(t.points, dtype=float))
            T_target_source = gt.relative(t.stamp_ns, s.stamp_ns)
            info = verifier.information(surfaces[tid], np.asarray(s.points, dtype=float)[::2], T_target_source)
            if info is None:
                continue
            best = min(best, float(info.horizontal_sigmas_m[1]))
            if not verifier.degenerate(info):
                out.append(sid)
                break
        sig[sid] = best
    return Registrability(sorted(out), len(positive_sources), sig)
