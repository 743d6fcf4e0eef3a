"""Where this mission is on the prior maps: the detector's relocalisation estimate and the candidate search.

Before relocalisation a submap's pose in the prior maps' frame is its DR pose (the frames share their origin),
uncertain by the offset bound (``prior_map.offset_m``, 2 sigma per axis) plus the DR drift since the start. A
closure onto a prior map measures that pose; once ``prior_map.anchor_closures`` of them, from different
submaps, agree under DR between them, the newest is the *anchor*: later submaps are predicted from it through DR,
with its covariance plus the drift since it, and every closure that passes the verification under that
prediction becomes the new anchor. One closure alone never shrinks the search: a wrong first closure cannot
lock the prior-map search onto a wrong place.
"""
from __future__ import annotations

import numpy as np

from ..config.detection import CandidateConfig
from ..config.prior_map import PriorMapConfig
from ..geometry import adjoint, inv, se3_delta
from ..types import LoopClosure, Submap
from ..verification.drift import DriftTrack, horizontal_sigma, mahalanobis2
from .candidates import CentreIndex


class PriorMapSearch:
    def __init__(self, track: DriftTrack, config: PriorMapConfig | None, gate: float):
        from ..ingest.prior_map import offset_covariance

        self.config = config or PriorMapConfig()
        self.track = track  # this mission's DR uncertainty (shared with the detector)
        self.gate = gate  # chi2(6) level of the DR gate
        self.offset_cov = offset_covariance(self.config)
        self.maps: list = []
        self.submaps: dict[int, Submap] = {}
        self._map_of: dict[int, str] = {}
        self._index = CentreIndex(100.0)
        self._first: int | None = None  # this mission's first submap id (the drift since the start)
        self._T_odom: dict[int, np.ndarray] = {}  # DR poses of submaps with a measured map pose
        self.anchor: tuple[int, np.ndarray, np.ndarray] | None = None  # (id, T_map_submap, covariance)
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # measured, not confirmed yet

    def add_map(self, pm) -> None:
        for t in pm.submaps:
            if t.id in self.submaps:
                raise ValueError(f"prior submap id {t.id} added twice")
            self.submaps[t.id] = t
            self._map_of[t.id] = pm.name
            self._index.add(t.id, t.T_odom_submap[:2, 3])
        self.maps.append(pm)

    def name_of(self, target_id: int) -> str:
        return self._map_of[target_id]

    @property
    def relocalised(self) -> bool:
        return self.anchor is not None

    def _from(self, ref: tuple[int, np.ndarray, np.ndarray], s: Submap) -> tuple[np.ndarray, np.ndarray]:
        """A measured map pose of submap ``ref`` carried to ``s`` through DR: (T_map_s, covariance, right
        perturbation in s's frame)."""
        rid, T_map_r, C_r = ref
        T_r_s = inv(self._T_odom[rid]) @ s.T_odom_submap
        A = adjoint(inv(T_r_s))
        return T_map_r @ T_r_s, A @ C_r @ A.T + self.track.relative_covariance(rid, s.id)

    def predict(self, s: Submap) -> tuple[np.ndarray, np.ndarray]:
        """(T_map_s, (6, 6) covariance) of submap ``s`` (already on the drift track) in the prior maps' frame."""
        if self._first is None:
            self._first = s.id
        if self.anchor is not None:
            return self._from(self.anchor, s)
        A = adjoint(inv(s.T_odom_submap))  # world-frame offset -> right perturbation in s
        return s.T_odom_submap.copy(), A @ self.offset_cov @ A.T + self.track.relative_covariance(self._first, s.id)

    def candidates(self, T_map_s: np.ndarray, C: np.ndarray, c: CandidateConfig) -> list[int]:
        """Prior submaps whose centres lie within the base radius + search_sigmas x the horizontal 1-sigma."""
        return self._index.query(T_map_s[:2, 3], c.search_radius_base_m + c.search_sigmas * horizontal_sigma(C))

    def closures_found(self, s: Submap, closures: list[LoopClosure]) -> None:
        """Update the relocalisation with the verified closures of ``s`` onto the prior maps."""
        if not closures:
            return
        lc = min(closures, key=lambda c: float(np.trace(c.covariance[:3, :3])))
        meas = (s.id, self.submaps[lc.target_id].T_odom_submap @ lc.T_target_source, np.asarray(lc.covariance))
        self._T_odom[s.id] = np.asarray(s.T_odom_submap, dtype=float)
        if self.anchor is not None:
            self.anchor = meas
            return
        agree = 1 + sum(1 for p in self._pending if p[0] != s.id and self._agrees(p, meas, s))
        if agree >= self.config.anchor_closures:
            self.anchor, self._pending = meas, []
        else:
            self._pending = (self._pending + [meas])[-20:]

    def _agrees(self, ref, meas, s: Submap) -> bool:
        T_pred, C_pred = self._from(ref, s)
        return mahalanobis2(se3_delta(T_pred, meas[1]), C_pred + meas[2]) <= self.gate
