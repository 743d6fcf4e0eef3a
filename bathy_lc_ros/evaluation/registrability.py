"""Which overlapping pairs the seabed itself lets any registration constrain: the recall ceiling of a mission.

A pair is *registrable* when, at its true relative pose, the verifier's own covariance (point-to-plane information
of the overlap, verification/information.py) passes its degeneracy test (``max_horizontal_sigma_m``,
``max_yaw_sigma_deg``), resolves along its weakest direction (``PairVerifier.unresolved``) and passes the
landscape part of its ambiguity test (no distinct, DR-plausible shift of the source fits about as well:
``PairVerifier.ambiguity_at``): whatever the front-end, the network or the GICP start, the
verifier publishes no closure the seabed does not pin down. A source submap is registrable when one of its truly
overlapping targets is. On a featureless plain, along a single straight trench or on sand waves with DR worse
than their spacing many overlaps are not: the families report shows recall next to this ceiling.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config.detection import DetectionConfig
from ..config.drift import DriftConfig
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
                        drift: DriftConfig | None = None, max_targets: int = 3) -> Registrability:
    """Registrable sources among ``positive_sources``: for each, its ``max_targets`` most-overlapping targets
    (``overlap``: (source, target) → GT overlap fraction, those ≥ ``min_overlap``) are tested at the true pose,
    most-overlapping first, until one passes. ``drift``: the DR model the detector uses (the ambiguity test's
    reach: DR-plausible shifts only)."""
    from ..verification.drift import DriftModel, DriftTrack

    by_id = {s.id: s for s in submaps}
    verifier = PairVerifier(detection, drift=drift)
    track = DriftTrack(DriftModel(drift))
    for s in submaps:
        track.add(s.id, s.T_odom_submap, s.travelled_m)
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
            Pfit = np.asarray(s.points, dtype=float)[::2]
            info = verifier.information(surfaces[tid], Pfit, T_target_source)
            if info is None:
                continue
            best = min(best, float(info.horizontal_sigmas_m[1]))
            if verifier.degenerate(info):
                continue
            if not verifier.unresolved(t, surfaces[tid], Pfit, T_target_source, info) and not verifier.ambiguity_at(
                    s, t, T_target_source, info, track.relative_covariance(tid, sid), surfaces[tid]):
                out.append(sid)
                break
        sig[sid] = best
    return Registrability(sorted(out), len(positive_sources), sig)
