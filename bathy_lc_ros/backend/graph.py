"""Pose graph: one gtsam Pose3 per submap, DR between-factors (the drift model's random walk), loop closures, iSAM2.

Frames: ``odom`` = dead reckoning, ``map`` = optimised; ``map`` coincides with ``odom`` at the first submap (tiny
prior). Covariances: 6x6, x y z rx ry rz, right perturbation (see convert.py). Which closures are in the graph:
closures.py (pairwise consistency maximisation + a gate against the estimate).
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass

import gtsam
import numpy as np

from .. import geometry as geo
from ..config.backend import BackendConfig
from ..config.drift import DriftConfig
from ..types import Trajectory
from ..verification.drift import HORIZONTAL
from .closures import ClosureChanges, ClosureSelection, _Closure
from .convert import _PERM, check_T, from_gtsam_cov
from .convert import key as _key, pose3 as _pose3
from .dr_bias import (BLOCKS_PER_TAU, bias_key, bias_prior, bias_sigmas, bias_transition_factor, dr_bias_factor,
                      distortion_error_key, distortion_error_prior,
                      markov_coefficient, read_bias)
from .dr_scale import DrScaleLearning
from .pcm import ConsistencyPool, Key

log = logging.getLogger("bathy_lc_ros.backend")


@dataclass
class _SubmapNode:
    id: int
    stamp_ns: int
    T_odom_submap: np.ndarray
    travelled_m: float | None


class PoseGraph(ClosureSelection, DrScaleLearning):
    """Incremental submap pose graph (iSAM2) with PCM + gate closure selection (closures.py) and a batch
    Levenberg–Marquardt reference."""

    def __init__(self, config: BackendConfig | None = None, drift: DriftConfig | None = None):
        from ..verification.drift import DriftModel, DriftTrack, chi2_threshold

        self.config = c = config if config is not None else BackendConfig()
        self.drift = DriftModel(drift)
        self._track = DriftTrack(self.drift)
        self._T_odom = np.zeros((16, 4, 4))  # DR pose by position along the track (capacity grows)
        self._S = np.zeros((16, 6, 6))  # odom-frame prefix sums of the DR segment covariances
        self._nodes: list[_SubmapNode] = []
        self._index: dict[int, int] = {}  # submap id -> position in _nodes
        self._base = gtsam.NonlinearFactorGraph()  # prior + DR factors
        self._graph_cache: gtsam.NonlinearFactorGraph | None = None
        self._closures: dict[Key, _Closure] = {}  # the pool, by (source_id, target_id)
        self._pairs: dict[frozenset, Key] = {}
        self._kept: dict[Key, tuple[int, ...]] = {}  # closures in the graph -> their iSAM2 factor indices
        self._distortion_active = False  # the kept closures' distortion measurements in the graph (closures.py)
        self._pool = ConsistencyPool(chi2_threshold(6, c.pcm_level), enabled=c.pcm)
        self._gate_threshold = chi2_threshold(6, c.gate_level)
        self._version = 0  # bumped whenever the set of closure factors changes
        self._status: dict[Key, str] = {}  # final verdicts of closures not in the pool
        self._rejected: Counter = Counter()  # validation / update failures (per call)
        self._removed: Counter = Counter()  # removed:<reason>
        self._failures = 0
        self._last = ClosureChanges()
        self._isam = self._new_isam()
        self._estimate = gtsam.Values()  # last good iSAM2 estimate
        self._first = 0  # position of this mission's first submap (prior-map submaps come first)
        self._offset_cov: np.ndarray | None = None  # the unknown odom -> prior-map offset (world frame)
        self._prior_missions = 0  # prior maps optimised jointly (each has its own DR bias)
        self._bias_sigmas = bias_sigmas(c.dr_bias_scale_sigma, c.dr_bias_course_sigma_deg, c.dr_bias_drift_sigma_mps)
        self._bias_blocks: dict[int, list[int]] = {}  # mission -> [first stamp ns, last bias block]
        self._dr_k = (1.0, 1.0)  # sigma factors in force on this mission's DR random walk and bias prior
        self._dr_k_learned = (1.0, 1.0)  # the latest learned ones (dr_scale_learning)
        self._dr_k_closures = 0  # closures it was learned from
        self._dr_evidence = float("nan")  # how clearly those closures show DR to be off (verification/drift.py)
        self._dr_rescales = 0
        self._mission_base_start = 0  # index in _base of this mission's first factor

    # ------------------------------------------------------------------ factors in force
    @property
    def _graph(self) -> gtsam.NonlinearFactorGraph:
        """Every factor in force: prior, DR, the closures in the graph (rebuild / batch reference)."""
        if self._graph_cache is None:
            g = gtsam.NonlinearFactorGraph()
            g.push_back(self._base)
            for k in self._kept:
                for f in self._factors_of(k):
                    g.add(f)
            self._graph_cache = g
        return self._graph_cache

    # ------------------------------------------------------------------ building the graph
    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        params.setFactorization(self.config.factorization)
        isam = gtsam.ISAM2(params)
        # pybind copies a C++ Values into every Python CustomFactor call (the DR-bias factors) unless a Python object
        # already wraps it: holding iSAM2's linearisation point makes those calls O(1) instead of O(submaps)
        # (measured on the paper mission's back-end: 158 s -> 73 s, identical poses; test_dr_bias).
        self._theta = isam.getLinearizationPoint()
        return isam

    def _dr_noise(self, distance_m: float, mission: int = 0) -> gtsam.noiseModel.Base:
        """The drift model's segment noise: variance grows linearly with distance (a random walk), so the
        accumulated DR uncertainty does not depend on the submap spacing. This mission's x, y and yaw sigmas are
        times the learned random-walk scale (``dr_scale_learning``, dr_scale.py), its x, y times
        ``dr_residual_fraction`` with the DR bias on."""
        sig = np.sqrt(np.diag(self.drift.segment_covariance(distance_m)))
        if mission == 0 and self._dr_k[0] != 1.0:
            h = list(HORIZONTAL)
            sig[h] = np.maximum(sig[h] * self._dr_k[0], np.sqrt(self.drift.floor[h]))
        if self.config.dr_bias and mission == 0:  # the bias factor explains the systematic part (a prior map's
            # joint DR chain keeps the whole walk: what it drifted is seen only through the closures onto it)
            sig[:2] = np.maximum(sig[:2] * self.config.dr_residual_fraction, self.drift.cfg.min_sigma_trans_m)
        return gtsam.noiseModel.Diagonal.Sigmas(sig[_PERM])  # gtsam order

    def _bias_sigmas_of(self, mission: int) -> np.ndarray:
        """A mission's DR bias prior sigmas: this mission's times the learned bias scale."""
        return self._bias_sigmas * self._dr_k[1] if mission == 0 else self._bias_sigmas

    def _add_bias(self, mission: int, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                  stamp_ns: int) -> None:
        """A mission's DR bias variable (its first block) and its prior (nothing when ``dr_bias`` is off)."""
        if self.config.dr_bias:
            values.insert(bias_key(mission), np.zeros(4))
            graph.add(bias_prior(bias_key(mission), self._bias_sigmas_of(mission)))
            self._bias_blocks[mission] = [int(stamp_ns), 0]
        if mission == 0 and self._distortion_error_sigmas() is not None:
            values.insert(distortion_error_key(0), np.zeros(2))
            graph.add(distortion_error_prior(distortion_error_key(0), self._distortion_error_sigmas()))

    def _distortion_error_sigmas(self) -> np.ndarray | None:
        """(shear rad, stretch) sigmas of this mission's systematic distortion-measurement error, None when the
        closures' distortion is not used as a bias measurement or taken as independent."""
        c = self.config
        sig = np.array([np.radians(c.distortion_bias_systematic_deg), c.distortion_bias_systematic_scale])
        if not self._distortion_measures_bias() or not np.all(sig > 0.0):
            return None
        return sig

    def _bias_block_at(self, mission: int, stamp_ns: int) -> int:
        """The Gauss-Markov bias block of ``stamp_ns`` (blocks of a quarter correlation time from the first submap;
        negative before it)."""
        block_s = self.config.dr_bias_correlation_s / BLOCKS_PER_TAU
        return int((int(stamp_ns) - self._bias_blocks[mission][0]) * 1e-9 // block_s)

    def _bias_block_key(self, mission: int, stamp_ns: int, graph: gtsam.NonlinearFactorGraph,
                        values: gtsam.Values) -> int:
        """The bias key in force at ``stamp_ns``: the constant bias, or the Gauss-Markov block of that time (the
        blocks up to it are added with their transition factors)."""
        tau = self.config.dr_bias_correlation_s
        if tau <= 0.0:
            return bias_key(mission)
        last = self._bias_blocks[mission][1]
        block = max(self._bias_block_at(mission, stamp_ns), last)
        a = markov_coefficient(tau / BLOCKS_PER_TAU, tau)
        for k in range(last + 1, block + 1):
            prev_key = bias_key(mission, k - 1)
            init = a * self._estimate.atVector(prev_key) if self._estimate.exists(prev_key) else np.zeros(4)
            values.insert(bias_key(mission, k), init)
            graph.add(bias_transition_factor(prev_key, bias_key(mission, k), a, self._bias_sigmas_of(mission)))
        self._bias_blocks[mission][1] = block
        return bias_key(mission, block)

    def _dr_factor(self, prev: _SubmapNode, node: _SubmapNode, mission: int, graph: gtsam.NonlinearFactorGraph,
                   values: gtsam.Values) -> gtsam.NonlinearFactor:
        """The DR factor from ``prev`` to ``node``: through the mission's bias (the block at the segment's middle),
        or a plain random-walk between."""
        c = self.config
        Z = geo.inv(prev.T_odom_submap) @ node.T_odom_submap
        if node.travelled_m is not None and prev.travelled_m is not None:
            dist = max(node.travelled_m - prev.travelled_m, 0.0)
        else:
            dist = float(np.linalg.norm(Z[:3, 3]))
        noise = self._dr_noise(dist, mission)
        if c.dr_bias:
            kb = self._bias_block_key(mission, (prev.stamp_ns + node.stamp_ns) // 2, graph, values)
            return dr_bias_factor(_key(prev.id), _key(node.id), kb, Z, self._heading(prev),
                                  (node.stamp_ns - prev.stamp_ns) * 1e-9, noise)
        return gtsam.BetweenFactorPose3(_key(prev.id), _key(node.id), _pose3(Z), noise)

    def dr_bias(self, mission: int = 0, stamp_ns: int | None = None):
        """The estimated DR bias (``DrBias``: scale, course, drift) of this mission (0) or a joint prior map
        (1, 2, ... in the order added); a Gauss-Markov bias: its block at ``stamp_ns`` (default the latest).
        None when ``dr_bias`` is off."""
        blocks = self._bias_blocks.get(mission)
        if not blocks:
            return None
        block = blocks[1]
        if stamp_ns is not None and self.config.dr_bias_correlation_s > 0.0:
            block = min(max(self._bias_block_at(mission, stamp_ns), 0), block)
        return read_bias(self._estimate, bias_key(mission, block))

    def add_prior_map(self, submaps, config=None, dr: dict | None = None, closures=()) -> None:
        """Submaps of an earlier mission (``Submap``-like: internal ``id``, ``stamp_ns``, ``T_odom_submap`` = its
        corrected T_map_submap), before this mission's first submap; this mission's first submap gets a prior as
        loose as the unknown offset between the frames (``PriorMapConfig``), so closures onto them correct it.

        ``prior_map.poses`` ``fixed`` (or no ``dr``): their poses are held by tight priors, and PCM's cycles take
        their relative poses as known. ``joint`` (``dr``: id -> (T_odom_submap DR, travelled_m); ``closures``: that
        mission's closures, internal ids): the prior mission's graph is rebuilt (its first pose held, DR between its
        submaps, its closures through PCM and the gate again) and optimised jointly with this one, so a prior map
        worse than this mission's DR is corrected by it instead of bending it. Either way PCM's cycles through the
        offset carry its covariance (a closure onto a prior map and one within this mission never contradict
        each other)."""
        from ..config.prior_map import PriorMapConfig
        from ..ingest.prior_map import offset_covariance

        if len(self._nodes) > self._first:
            raise ValueError("prior maps are added before this mission's first submap")
        c = config or PriorMapConfig()
        joint = dr is not None and c.poses == "joint"
        sig = np.r_[np.full(3, np.radians(c.pose_sigma_deg)), np.full(3, c.pose_sigma_m)]
        fixed = np.eye(6) * 1e-8  # PCM: the prior map's relative poses are known (its closures' errors dominate)
        g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
        first = len(self._nodes)
        if joint:
            self._prior_missions += 1
        prev = None
        for sm in submaps:
            sid = int(sm.id)
            if sid in self._index:
                raise ValueError(f"duplicate submap id {sid}")
            T = check_T(sm.T_odom_submap, f"prior submap {sid} T_map_submap")
            vals.insert(_key(sid), _pose3(T))
            if not joint:
                g.add(gtsam.PriorFactorPose3(_key(sid), _pose3(T), gtsam.noiseModel.Diagonal.Sigmas(sig)))
                node, seg = _SubmapNode(sid, int(sm.stamp_ns), T, None), fixed
            else:
                T_dr, trav = dr[sid]
                node = _SubmapNode(sid, int(sm.stamp_ns), check_T(T_dr, f"prior submap {sid} DR pose"), float(trav))
                if prev is None:  # as in its own run: its map coincides with its odom at the first submap
                    g.add(gtsam.PriorFactorPose3(_key(sid), _pose3(T), gtsam.noiseModel.Diagonal.Sigmas(sig)))
                    seg = offset_covariance(c) if first else None  # a second prior map: its own frame
                    self._add_bias(self._prior_missions, g, vals, node.stamp_ns)
                else:
                    seg = None
                    g.add(self._dr_factor(prev, node, self._prior_missions, g, vals))
            self._index[sid] = len(self._nodes)
            self._nodes.append(node)
            self._track_add(node, segment_cov=seg)
            prev = node
        if g.size() and self._update(g, vals) is None:
            raise RuntimeError("iSAM2 update failed while adding the prior map")
        self._base.push_back(g)
        self._graph_cache = None
        self._first = len(self._nodes)
        self._offset_cov = offset_covariance(c)
        for lc in closures:  # the prior mission's own closures, judged again with everything else
            self.add_loop_closure(lc)

    @property
    def _mission(self) -> list[_SubmapNode]:
        return self._nodes[self._first:]

    def add_submap(self, submap_id: int, stamp_ns: int, T_odom_submap: np.ndarray,
                   travelled_m: float | None = None) -> None:
        """Add the next submap (its centre-ping DR pose). Ids and stamps must strictly increase."""
        if isinstance(submap_id, bool) or not isinstance(submap_id, (int, np.integer)) or submap_id < 0:
            raise ValueError(f"submap_id must be a non-negative int, got {submap_id!r}")
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
            raise ValueError(f"stamp_ns must be an int (nanoseconds), got {stamp_ns!r}")
        submap_id, stamp_ns = int(submap_id), int(stamp_ns)
        if submap_id in self._index:
            raise ValueError(f"duplicate submap id {submap_id}")
        if travelled_m is not None and not np.isfinite(travelled_m):
            raise ValueError(f"submap {submap_id}: travelled_m must be finite, got {travelled_m!r}")
        T_odom_submap = check_T(T_odom_submap, f"submap {submap_id} T_odom_submap")
        node = _SubmapNode(submap_id, stamp_ns, T_odom_submap, None if travelled_m is None else float(travelled_m))
        new_graph, new_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        blocks_before = {m: list(v) for m, v in self._bias_blocks.items()}
        if len(self._nodes) == self._first:
            self._mission_base_start = self._base.size()
            new_graph.add(self._first_prior(node))
            self._add_bias(0, new_graph, new_values, stamp_ns)
            T_map_submap_init = T_odom_submap
        else:
            prev = self._nodes[-1]
            if submap_id <= prev.id or stamp_ns <= prev.stamp_ns:
                raise ValueError(f"submap {submap_id} (stamp {stamp_ns}) arrives out of order: the last one is "
                                 f"{prev.id} (stamp {prev.stamp_ns}); ids and stamps must strictly increase")
            T_prev_cur = geo.inv(prev.T_odom_submap) @ T_odom_submap
            if node.travelled_m is not None and prev.travelled_m is not None and node.travelled_m < prev.travelled_m:
                raise ValueError(f"submap {submap_id}: travelled_m {node.travelled_m} decreases "
                                 f"(previous {prev.travelled_m})")
            new_graph.add(self._dr_factor(prev, node, 0, new_graph, new_values))
            T_map_prev = self._estimate.atPose3(_key(prev.id)).matrix()
            T_map_submap_init = T_map_prev @ T_prev_cur  # DR through the current correction
        new_values.insert(_key(submap_id), _pose3(T_map_submap_init))
        if self._update(new_graph, new_values) is None:
            self._bias_blocks = blocks_before  # the new bias blocks did not go in either
            raise RuntimeError(f"submap {submap_id}: iSAM2 update failed; the submap was not added")
        self._base.push_back(new_graph)
        self._graph_cache = None
        self._index[submap_id] = len(self._nodes)
        self._nodes.append(node)
        self._track_add(node, segment_cov=self._offset_cov if len(self._nodes) == self._first + 1 else None)
        self._last = ClosureChanges()

    def _first_prior(self, node: _SubmapNode) -> gtsam.NonlinearFactor:
        """The prior on this mission's first submap: pinned to odom, or as loose as the offset onto a prior map."""
        c = self.config
        sig = np.r_[np.full(3, np.radians(c.prior_sigma_rot_deg)), np.full(3, c.prior_sigma_trans_m)]
        if self._offset_cov is not None:  # onto a prior map: as loose as the offset between the frames
            sig = np.maximum(sig, np.sqrt(np.diag(self._offset_cov))[_PERM])
        return gtsam.PriorFactorPose3(_key(node.id), _pose3(node.T_odom_submap), gtsam.noiseModel.Diagonal.Sigmas(sig))

    def _track_add(self, node: _SubmapNode, segment_cov: np.ndarray | None = None) -> None:
        """The drift track (prefix sums of the DR covariance, odom frame) that PCM's cycles use; ``segment_cov``
        (odom frame) replaces the drift model's for the segment ending here."""
        n = len(self._nodes) - 1
        if n >= len(self._T_odom):
            self._T_odom = np.concatenate([self._T_odom, np.zeros_like(self._T_odom)])
            self._S = np.concatenate([self._S, np.zeros_like(self._S)])
        self._track.add(node.id, node.T_odom_submap, node.travelled_m,
                        None if segment_cov is None or n == 0 else segment_cov)
        A = geo.adjoint(node.T_odom_submap)  # relative_covariance is in the later pose's frame: back to odom
        self._T_odom[n] = node.T_odom_submap
        self._S[n] = A @ self._track.relative_covariance(self._nodes[0].id, node.id) @ A.T

    # ------------------------------------------------------------------ solving
    def _update(self, new_graph: gtsam.NonlinearFactorGraph, new_values: gtsam.Values, iterations: int = 1,
                remove: list[int] | None = None):
        """iSAM2 update (→ its first ISAM2Result); on failure rebuild iSAM2 from the factors in force (without the
        new ones) → None."""
        try:
            first = result = self._isam.update(new_graph, new_values, list(remove or []))
            for _ in range(iterations - 1):  # extra GN steps (robust re-weighting) until nothing relinearises
                if result.getVariablesRelinearized() == 0:
                    break
                result = self._isam.update()
            self._estimate = self._isam.calculateEstimate()
            return first
        except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException surfaces as RuntimeError
            self._failures += 1
            log.error("iSAM2 update failed (%s); rebuilding from %d stored factors",
                      str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__,
                      self._graph.size())
            self._rebuild()
            return None

    def _rebuild(self) -> None:
        self._isam = self._new_isam()
        g = self._graph
        if g.size():
            idx = iter(list(self._isam.update(g, self._estimate).getNewFactorsIndices())[self._base.size():])
            for k in self._kept:  # the order of self._graph
                self._kept[k] = tuple(int(next(idx)) for _ in self._factors_of(k))
            self._estimate = self._isam.calculateEstimate()

    def update(self, iterations: int = 1) -> None:
        """Extra iSAM2 iterations (relinearise / converge) without new factors."""
        if self._nodes:
            self._update(gtsam.NonlinearFactorGraph(), gtsam.Values(), iterations)

    def _poses(self, values: gtsam.Values) -> dict[int, np.ndarray]:
        """This mission's submaps (not the prior maps')."""
        return {n.id: values.atPose3(_key(n.id)).matrix() for n in self._mission}

    def prior_poses(self) -> dict[int, np.ndarray]:
        """Prior-map submap id (internal) -> T_map_submap, current estimate (held fixed unless ``joint``)."""
        return {n.id: self._estimate.atPose3(_key(n.id)).matrix() for n in self._nodes[:self._first]}

    def optimized_poses(self) -> dict[int, np.ndarray]:
        """Submap id -> T_map_submap (4x4), current iSAM2 estimate."""
        return self._poses(self._estimate)

    def batch_optimize(self, max_iterations: int = 100) -> dict[int, np.ndarray]:
        """Levenberg–Marquardt on the factors in force from the DR initial values (reference; iSAM2 untouched)."""
        if not self._mission:
            return {}
        initial = gtsam.Values()
        for n in self._nodes:
            initial.insert(_key(n.id), _pose3(n.T_odom_submap))
        for m, (_, last) in self._bias_blocks.items():
            for k in range(last + 1):
                initial.insert(bias_key(m, k), np.zeros(4))
        if self._distortion_error_sigmas() is not None:
            initial.insert(distortion_error_key(0), np.zeros(2))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        params.setRelativeErrorTol(1e-10)
        params.setAbsoluteErrorTol(1e-12)
        return self._poses(gtsam.LevenbergMarquardtOptimizer(self._graph, initial, params).optimize())

    def corrections(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps_ns (N,), T_map_odom per submap (N, 4, 4)) from the current estimate."""
        stamps = np.array([n.stamp_ns for n in self._mission], dtype=np.int64)
        C = np.array([self._estimate.atPose3(_key(n.id)).matrix() @ geo.inv(n.T_odom_submap) for n in self._mission])
        return stamps, C.reshape(-1, 4, 4)

    def T_map_odom(self) -> np.ndarray:
        """Correction at the latest submap (identity before the first one)."""
        if not self._mission:
            return np.eye(4)
        n = self._nodes[-1]
        return self._estimate.atPose3(_key(n.id)).matrix() @ geo.inv(n.T_odom_submap)

    def corrected_trajectory(self, traj: Trajectory) -> Trajectory:
        """Every DR pose T_odom_base → T_map_base, T_map_odom interpolated between bracketing submaps."""
        stamps = np.asarray(traj.stamps_ns, dtype=np.int64)
        poses = np.asarray(traj.poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(stamps):
            raise ValueError(f"trajectory: need (K, 4, 4) poses matching {len(stamps)} stamps, got {poses.shape}")
        if not self._mission:
            return Trajectory(stamps.copy(), poses.copy())
        s, C = self.corrections()
        C_t = _interp_corrections(s, C, stamps)
        return Trajectory(stamps.copy(), np.einsum("kij,kjl->kil", C_t, poses))

    def marginal_covariance(self, submap_id: int) -> np.ndarray:
        """6x6 marginal covariance of a submap pose (x y z rx ry rz, body frame), from iSAM2."""
        if submap_id not in self._index:
            raise ValueError(f"unknown submap id {submap_id}")
        return from_gtsam_cov(self._isam.marginalCovariance(_key(submap_id)))

    @property
    def stats(self) -> dict:
        """submaps; closures_accepted (in the graph now); closures_rejected {reason: n}: refusals per call
        (unknown_submap, self_loop, duplicate, bad_pose, bad_covariance, update_failed), the pooled closures held
        out now (pcm_inconsistent, inconsistent_with_graph) and removals (removed:<reason>); update_failures;
        dr_bias (this mission's estimate: scale, course_deg, drift_mps; with ``distortion_bias``: the closures in the
        graph that measure it by their distortion and the shared systematic error) when ``dr_bias`` is on; dr_scale (the
        sigma factors in force on the DR random walk and bias prior, the latest learned pair, the evidence, rebuilds)
        when ``dr_scale_learning`` is on (dr_scale.py)."""
        rejected = Counter(self._rejected)
        for k in self._closures:
            if k not in self._kept:
                rejected[self._state(k)] += 1
        rejected.update(self._removed)
        out = {"submaps": len(self._mission), "closures_accepted": len(self._kept),
               "closures_rejected": dict(rejected), "update_failures": self._failures}
        if self._first:
            out["prior_submaps"] = self._first
        if self.config.dr_scale_learning:
            out["dr_scale"] = {"walk": self._dr_k[0], "bias": self._dr_k[1], "learned": list(self._dr_k_learned),
                               "evidence": self._dr_evidence if np.isfinite(self._dr_evidence) else None,
                               "rebuilds": self._dr_rescales}
        bias = self.dr_bias()
        if bias is not None:
            out["dr_bias"] = {"scale": bias.scale, "course_deg": float(np.degrees(bias.course_rad)),
                              "drift_mps": list(bias.drift_mps)}
            if self.config.distortion_bias != "off":  # the closures in the graph that measure it by their distortion
                out["dr_bias"]["distortion_measurements"] = self._distortion_count()
                out["dr_bias"]["distortion_in_graph"] = self._distortion_active
                if self._estimate.exists(distortion_error_key(0)):
                    e = self._estimate.atVector(distortion_error_key(0))
                    out["dr_bias"]["distortion_error"] = {"shear_deg": float(np.degrees(e[0])), "stretch": float(e[1])}
        return out


def _interp_corrections(s: np.ndarray, C: np.ndarray, t: np.ndarray) -> np.ndarray:
    """geo.interpolate_T of the corrections C (at stamps s) at stamps t, vectorised; clamped at both ends."""
    out = np.empty((len(t), 4, 4))
    if len(s) == 1:
        out[:] = C[0]
        return out
    k = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(s) - 2)
    alpha = np.clip((t - s[k]) / (s[k + 1] - s[k]).astype(float), 0.0, 1.0)
    w = np.array([geo.so3_log(C[i, :3, :3].T @ C[i + 1, :3, :3]) for i in range(len(s) - 1)])[k] * alpha[:, None]
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-12
    ax = np.where(small[:, None], 0.0, w / np.where(small, 1.0, th)[:, None])
    K = np.zeros((len(t), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -ax[:, 2], ax[:, 1], -ax[:, 0]
    K -= np.swapaxes(K, 1, 2)
    dR = np.eye(3) + np.sin(th)[:, None, None] * K + (1 - np.cos(th))[:, None, None] * K @ K
    out[:] = np.eye(4)
    out[:, :3, :3] = C[k, :3, :3] @ dR
    out[:, :3, 3] = (1 - alpha)[:, None] * C[k, :3, 3] + alpha[:, None] * C[k + 1, :3, 3]
    return out
