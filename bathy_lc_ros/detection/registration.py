"""Coarse (SVD / RANSAC on keypoint matches) and fine (GICP) registration of two submaps.

All transforms are ``T_target_source`` (maps source-frame points into the target frame).
Covariances are 6x6 in the order x y z rotX rotY rotZ, for a right (source-frame) perturbation:
T_true = T_est @ exp(delta).
"""
from __future__ import annotations

import dataclasses
import math
from itertools import combinations
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..config.detection import RegistrationConfig
from ..geometry import make_T, so3_log, transform_points

# small_gicp orders its Hessian [rx ry rz tx ty tz]; ours is [x y z rx ry rz].
_SG_TO_XYZRPY = np.array([3, 4, 5, 0, 1, 2])


class RansacResult(NamedTuple):
    T_target_source: np.ndarray | None  # (4, 4); None when no hypothesis had enough inliers
    inlier_mask: np.ndarray  # (N,) bool


class CoarseAlignment(NamedTuple):
    T_target_source: np.ndarray | None  # (4, 4) SVD on the best <= svd_max_matches inliers; None on failure
    inlier_mask: np.ndarray  # (N,) bool, RANSAC inliers
    num_inliers: int


class Registration(NamedTuple):
    """GICP result. ``covariance`` = inverse of ``information`` (floored), order x y z rotX rotY rotZ."""

    T_target_source: np.ndarray  # (4, 4)
    converged: bool
    fitness: float  # fraction of (downsampled) source points with a target neighbour within max corr. distance
    rmse: float  # RMS nearest-neighbour distance of those points (m)
    num_inliers: int  # GICP correspondences at the final pose
    iterations: int
    information: np.ndarray | None  # (6, 6); None from GicpPair.align(full=False)
    covariance: np.ndarray | None  # (6, 6)


def _points(P, name: str, min_n: int = 1) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {P.shape}")
    if P.shape[0] < min_n:
        raise ValueError(f"{name} needs at least {min_n} points, got {P.shape[0]}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name} contains NaN or inf")
    return P


def _pair(P_source, P_target, min_n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    Ps, Pt = _points(P_source, "P_source", min_n), _points(P_target, "P_target", min_n)
    if Ps.shape != Pt.shape:
        raise ValueError(f"P_source and P_target must have the same shape, got {Ps.shape} and {Pt.shape}")
    return Ps, Pt


def _kabsch(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched weighted Kabsch: A, B (..., N, 3), w (..., N) → R (..., 3, 3), t (..., 3) with B ≈ R A + t."""
    w = w / np.sum(w, axis=-1, keepdims=True)
    ca, cb = np.einsum("...n,...ni->...i", w, A), np.einsum("...n,...ni->...i", w, B)
    H = np.einsum("...n,...ni,...nj->...ij", w, A - ca[..., None, :], B - cb[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(H.shape)
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cb - np.einsum("...ij,...j->...i", R, ca)
    return R, t


def svd_align(P_source, P_target, weights=None) -> np.ndarray:
    """Least-squares rigid T_target_source from matched points (Arun et al. 1987), reflection-safe.

    P_source, P_target (N, 3) with N >= 3; weights (N,) >= 0 (optional). Returns (4, 4).
    """
    Ps, Pt = _pair(P_source, P_target)
    w = np.ones(len(Ps)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(Ps),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"weights must be ({len(Ps)},), finite, >= 0 and not all zero")
    R, t = _kabsch(Ps, Pt, w)
    return make_T(R, t)


def _triangle_area(P: np.ndarray) -> np.ndarray:
    """P (S, 3, 3) → (S,) triangle areas."""
    return 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)


def _samples(n: int, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """(S, 3) index triples: every triple when there are few, else ``iterations`` random ones."""
    if math.comb(n, 3) <= iterations:
        return np.array(list(combinations(range(n), 3)), dtype=np.int64)
    return np.argsort(rng.random((iterations, n)), axis=1)[:, :3]


def _hypothesis_scores(Ps: np.ndarray, Pt: np.ndarray, cfg: RegistrationConfig, rng: np.random.Generator):
    """Every usable minimal-sample hypothesis: (inlier masks (S', N), MSAC scores (S',)), or None."""
    n, thr = len(Ps), cfg.ransac_inlier_threshold_m
    if n < max(3, cfg.ransac_min_inliers):
        return None
    idx = _samples(n, cfg.ransac_iterations, rng)
    A, B = Ps[idx], Pt[idx]  # (S, 3, 3)
    ok = (_triangle_area(A) >= cfg.ransac_min_sample_area_m2) & (_triangle_area(B) >= cfg.ransac_min_sample_area_m2)
    for a, b in ((0, 1), (0, 2), (1, 2)):  # rigid motion keeps side lengths
        ok &= np.abs(np.linalg.norm(A[:, a] - A[:, b], axis=1) - np.linalg.norm(B[:, a] - B[:, b], axis=1)) <= 2 * thr
    if not np.any(ok):
        return None
    R, t = _kabsch(A[ok], B[ok], np.ones((int(ok.sum()), 3)))
    res = np.linalg.norm(np.einsum("sij,nj->sni", R, Ps) + t[:, None, :] - Pt[None], axis=2)  # (S', N)
    inl = res <= thr
    return inl, inl.sum(1) * 1e6 - np.where(inl, res, thr).sum(1)  # MSAC-style tie-break


def _refit(Ps: np.ndarray, Pt: np.ndarray, mask: np.ndarray, thr: float) -> tuple[np.ndarray | None, np.ndarray]:
    """Refit on the inliers until the inlier set is stable."""
    T = None
    for _ in range(5):
        if mask.sum() < 3:
            return None, mask
        T = svd_align(Ps[mask], Pt[mask])
        new = np.linalg.norm(transform_points(T, Ps) - Pt, axis=1) <= thr
        if np.array_equal(new, mask):
            break
        mask = new
    return T, mask


def ransac_align(P_source, P_target, cfg: RegistrationConfig, rng: np.random.Generator) -> RansacResult:
    """Robust T_target_source from putative matches (row i of each array is one match).

    Minimal 3-point samples (near-collinear or non-congruent triangles skipped), best hypothesis by inlier
    count then summed residual, then refit on its inliers until the inlier set is stable.
    """
    hyps = ransac_hypotheses(P_source, P_target, cfg, rng, 1)
    return hyps[0] if hyps else RansacResult(None, np.zeros(len(np.asarray(P_source)), bool))


def ransac_hypotheses(P_source, P_target, cfg: RegistrationConfig, rng: np.random.Generator, k: int,
                      min_separation_m: float = 5.0, min_separation_deg: float = 5.0,
                      min_inlier_ratio: float = 0.5) -> list[RansacResult]:
    """Up to ``k`` distinct RANSAC hypotheses, best first (the first is :func:`ransac_align`'s): each the refit of
    the best remaining minimal-sample hypothesis whose transform differs from those kept by more than the
    separations, with at least ``cfg.ransac_min_inliers`` inliers and ``min_inlier_ratio`` of the first one's.
    Repetitive seabed gives several of similar support; elsewhere the runners-up are a few chance matches."""
    Ps, Pt = _pair(P_source, P_target, min_n=0)
    scored = _hypothesis_scores(Ps, Pt, cfg, rng)
    if scored is None:
        return []
    inl, score = scored
    out: list[RansacResult] = []
    seen_masks: set[bytes] = set()  # inlier sets already refitted (exact, by their bytes)
    for h in np.argsort(-score, kind="stable"):
        if len(out) >= k or score[h] < cfg.ransac_min_inliers * 1e6 - len(Ps) * cfg.ransac_inlier_threshold_m:
            break
        key = inl[h].tobytes()
        if key in seen_masks:
            continue
        seen_masks.add(key)
        T, mask = _refit(Ps, Pt, inl[h].copy(), cfg.ransac_inlier_threshold_m)
        if T is None or mask.sum() < cfg.ransac_min_inliers or (out and mask.sum() < min_inlier_ratio * out[0]
                                                                 .inlier_mask.sum()):
            continue
        if any(np.linalg.norm(T[:3, 3] - o.T_target_source[:3, 3]) < min_separation_m
               and rotation_angle_deg(T, o.T_target_source) < min_separation_deg for o in out):
            continue
        out.append(RansacResult(T, mask))
        if len(seen_masks) > 50 * k:
            break
    return out


def coarse_align(P_source, P_target, cfg: RegistrationConfig, rng: np.random.Generator) -> CoarseAlignment:
    """RANSAC, then the paper's SVD on the best ``svd_max_matches`` inliers (rows assumed sorted best first)."""
    T, mask = ransac_align(P_source, P_target, cfg, rng)
    if T is None:
        return CoarseAlignment(None, mask, 0)
    best = np.flatnonzero(mask)[: cfg.svd_max_matches]
    T = svd_align(np.asarray(P_source)[best], np.asarray(P_target)[best])
    return CoarseAlignment(T, mask, int(mask.sum()))


def rotation_angle_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle (degrees) of the rotation between two poses."""
    return float(np.degrees(np.linalg.norm(so3_log(np.asarray(T_a)[:3, :3].T @ np.asarray(T_b)[:3, :3]))))


# ---------------------------------------------------------------- GICP

def _sg_prepare(P: np.ndarray, cfg: RegistrationConfig):
    """small_gicp cloud (downsampled single-threaded: deterministic) with covariances, and its KdTree."""
    import small_gicp

    cloud = small_gicp.voxelgrid_sampling(P, cfg.voxel_m, 1) if cfg.voxel_m > 0 else small_gicp.PointCloud(P)
    tree = small_gicp.KdTree(cloud, cfg.num_threads)
    small_gicp.estimate_covariances(cloud, tree, cfg.num_neighbors, cfg.num_threads)
    return cloud, tree


class PreparedCloud:
    """One cloud ready for GICP, as source or target: the voxel-grid cloud with its covariances and k-d trees. Built
    once per submap and reused for every pair it is in (:class:`PreparedClouds`); ``points`` is the (N, 3) cloud it
    was built from."""

    def __init__(self, points, cfg: RegistrationConfig, name: str = "points"):
        self.points = _points(points, name, 10)
        self.key = _prepare_key(cfg)
        self.cloud, self.tree = _sg_prepare(self.points, cfg)
        self.xyz = self.cloud.points()[:, :3]
        self._kd = None

    @property
    def kd(self) -> cKDTree:
        """scipy k-d tree of the voxel-grid points (fitness and RMSE of a registration onto this target)."""
        if self._kd is None:
            self._kd = cKDTree(self.xyz)
        return self._kd


def _prepare_key(cfg: RegistrationConfig) -> tuple:
    return cfg.voxel_m, cfg.num_neighbors


class PreparedClouds:
    """A small LRU cache of :class:`PreparedCloud` keyed by the identity of the points array: a submap is prepared
    once however many candidate pairs it is in (each entry holds its array, so the id cannot be reused meanwhile)."""

    def __init__(self, cfg: RegistrationConfig, size: int = 24):
        from collections import OrderedDict

        self.cfg, self.size = cfg, int(size)
        self._lru: "OrderedDict[int, tuple[object, PreparedCloud]]" = OrderedDict()

    def get(self, points) -> PreparedCloud:
        k = id(points)
        hit = self._lru.get(k)
        if hit is None or hit[0] is not points:
            hit = self._lru[k] = (points, PreparedCloud(points, self.cfg))
        self._lru.move_to_end(k)
        while len(self._lru) > self.size:
            self._lru.popitem(last=False)
        return hit[1]


def _sg_align(tgt, tree, src, T_init: np.ndarray, cfg: RegistrationConfig, max_iterations: int):
    import small_gicp

    return small_gicp.align(tgt, src, tree, init_T_target_source=T_init, registration_type="GICP",
                            max_correspondence_distance=cfg.max_correspondence_distance_m,
                            num_threads=cfg.num_threads, max_iterations=max_iterations,
                            rotation_epsilon=math.radians(cfg.rotation_epsilon_deg),
                            translation_epsilon=cfg.translation_epsilon_m)


def _sg_align_chunked(tgt, tree, src, T_init: np.ndarray, cfg: RegistrationConfig) -> tuple[np.ndarray, bool, int,
                                                                                         object]:
    """small_gicp GICP up to ``cfg.max_iterations`` in chunks of ``cfg.stall_chunk_iterations`` → (T, converged,
    iterations, small_gicp's last result). It stops when small_gicp converges, or when a chunk moves less than the
    stall tolerances: a settled pose (Levenberg-Marquardt stuck rejecting every step, or a mm-level oscillation),
    which counts as converged."""
    chunk = cfg.stall_chunk_iterations or cfg.max_iterations
    check_stall = chunk < cfg.max_iterations  # one call (chunks off): small_gicp's own test alone
    T, done, iterations = np.asarray(T_init, dtype=float), 0, 0
    while done < cfg.max_iterations:
        n = min(chunk, cfg.max_iterations - done)
        r = _sg_align(tgt, tree, src, T, cfg, n)
        T_prev, T = T, np.asarray(r.T_target_source)
        done += n
        iterations += min(int(r.iterations) + 1, n)
        if r.converged or (check_stall and np.linalg.norm(T[:3, 3] - T_prev[:3, 3]) < cfg.stall_translation_m
                           and rotation_angle_deg(T_prev, T) < cfg.stall_rotation_deg):
            return T, True, iterations, r
    return T, False, iterations, r


def _o3d_align(Ps: np.ndarray, Pt: np.ndarray, T_init: np.ndarray, cfg: RegistrationConfig):
    """open3d GICP → (T_target_source, converged): converged if one more open3d iteration moves < epsilons."""
    import open3d as o3d

    reg = o3d.pipelines.registration

    def cloud(P):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        if cfg.voxel_m > 0:
            pc = pc.voxel_down_sample(cfg.voxel_m)
        pc.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(cfg.num_neighbors))
        return pc

    src, tgt = cloud(Ps), cloud(Pt)

    def run(T0, iterations):
        return np.asarray(reg.registration_generalized_icp(
            src, tgt, cfg.max_correspondence_distance_m, T0, reg.TransformationEstimationForGeneralizedICP(),
            reg.ICPConvergenceCriteria(1e-6, 1e-6, iterations)).transformation)

    T = run(np.asarray(T_init, dtype=float), cfg.max_iterations)
    step = np.linalg.inv(T) @ run(T, 1)
    converged = (np.linalg.norm(step[:3, 3]) < cfg.translation_epsilon_m
                 and rotation_angle_deg(np.eye(4), step) < cfg.rotation_epsilon_deg)
    return T, bool(converged)


def hessian_covariance(H_sg: np.ndarray, error: float, num_inliers: int, cfg: RegistrationConfig) -> np.ndarray:
    """Constraint covariance from small_gicp's GICP Hessian, order x y z rotX rotY rotZ.

    small_gicp minimises e = sum 0.5 r' M r with unit-less shape covariances (eigenvalues 1, 1, 1e-3), so
    H = sum J' M J is only known up to a scale. The residual variance per dimension,
    s2 = 2 e / (3 n - 6), gives that scale: cov = s2 * inv(H). Directions the data leave unconstrained
    (flat seabed: x, y, yaw) get huge but finite variances (eigenvalues clamped). Finally a floor,
    diag(cov_floor_trans_m^2 x3, cov_floor_rot^2 x3), is added since GICP's Hessian treats neighbouring
    points as independent and is over-confident.
    """
    H = np.asarray(H_sg, dtype=float)[np.ix_(_SG_TO_XYZRPY, _SG_TO_XYZRPY)]
    H = 0.5 * (H + H.T)
    s2 = 2.0 * float(error) / max(3 * int(num_inliers) - 6, 1)
    lam, V = np.linalg.eigh(H)
    lam = np.maximum(lam, max(float(lam.max()), 1e-12) * 1e-12)
    cov = s2 * (V / lam) @ V.T
    floor = np.array([cfg.cov_floor_trans_m] * 3 + [math.radians(cfg.cov_floor_rot_deg)] * 3) ** 2
    cov = 0.5 * (cov + cov.T) + np.diag(np.maximum(floor, 1e-12))
    return cov


class GicpPair:
    """The expert API: both clouds prepared once (voxel grid, covariances, k-d trees), then ``align(T_init)`` from
    as many initial poses as wanted (multi-hypothesis registration). :func:`gicp_align` is the one-call API."""

    def __init__(self, source_pts, target_pts, cfg: RegistrationConfig):
        self._init_prepared(PreparedCloud(source_pts, cfg, "source_pts"), PreparedCloud(target_pts, cfg, "target_pts"),
                             cfg)

    @classmethod
    def prepared(cls, source: PreparedCloud, target: PreparedCloud, cfg: RegistrationConfig) -> "GicpPair":
        """From clouds prepared already (:class:`PreparedClouds`) with the same ``cfg``."""
        if source.key != _prepare_key(cfg) or target.key != _prepare_key(cfg):
            raise ValueError("the prepared clouds were built with another voxel / neighbour configuration")
        pair = cls.__new__(cls)
        pair._init_prepared(source, target, cfg)
        return pair

    def _init_prepared(self, source: PreparedCloud, target: PreparedCloud, cfg: RegistrationConfig) -> None:
        self.cfg, self.source, self.target = cfg, source, target
        self.Ps, self.Pt = source.points, target.points
        self.src, self.tgt, self.tree = source.cloud, target.cloud, target.tree
        self._src_pts = source.xyz

    def align(self, T_init, max_correspondence_distance_m: float | None = None, full: bool = True) -> Registration:
        """GICP from T_init. Backend ``cfg.backend``: 'small_gicp' or 'open3d'. Whatever the backend, the Hessian
        (hence the covariance) comes from a small_gicp GICP linearisation at the final pose. Converged: small_gicp's
        step test, or a settled pose (:func:`_sg_align_chunked`); for open3d, one more open3d iteration moves less
        than the epsilons. Fitness and RMSE are computed here the same way for both backends.
        ``max_correspondence_distance_m``: instead of the configured one (the prepared clouds do not depend on it).
        ``full`` False (small_gicp; for a caller that scores poses itself, as the verifier does): no Hessian step at the
        final pose and no fitness query, so information and covariance are None, fitness and RMSE nan, and the
        inliers are those of GICP's last step (one step behind, under the convergence epsilons)."""
        cfg = self.cfg
        if max_correspondence_distance_m is not None:
            if not max_correspondence_distance_m > 0:
                raise ValueError(f"max_correspondence_distance_m must be > 0, got {max_correspondence_distance_m}")
            cfg = dataclasses.replace(cfg, max_correspondence_distance_m=float(max_correspondence_distance_m))
        T_init = np.asarray(T_init, dtype=float)
        if T_init.shape != (4, 4) or not np.all(np.isfinite(T_init)):
            raise ValueError(f"T_init must be a finite (4, 4) matrix, got shape {T_init.shape}")
        last = None
        if cfg.backend == "small_gicp":
            T, converged, iterations, last = _sg_align_chunked(self.tgt, self.tree, self.src, T_init, cfg)
        elif cfg.backend == "open3d":
            T, converged = _o3d_align(self.Ps, self.Pt, T_init, cfg)
            iterations = -1  # open3d does not report it
        else:
            raise ValueError(f"unknown GICP backend {cfg.backend!r}")
        if not np.all(np.isfinite(T)):
            raise ValueError("GICP returned a non-finite transform")
        if not full and last is not None:
            n_inl = int(last.num_inliers)
            return Registration(T, converged and n_inl >= 6, float("nan"), float("nan"), n_inl, iterations, None, None)
        ev = _sg_align(self.tgt, self.tree, self.src, T, cfg, 1)  # Hessian at the final pose (r.H: one step behind)
        n_inl = int(ev.num_inliers)
        cov = hessian_covariance(ev.H, ev.error, n_inl, cfg)
        d, _ = self.target.kd.query(transform_points(T, self._src_pts), distance_upper_bound=cfg.max_correspondence_distance_m)
        ok = np.isfinite(d)
        fitness, rmse = (float(ok.mean()), float(np.sqrt(np.mean(d[ok] ** 2)))) if ok.any() else (0.0, float("nan"))
        converged = converged and n_inl >= 6
        return Registration(T, converged, fitness, rmse, n_inl, iterations, np.linalg.inv(cov), cov)


def gicp_align(source_pts, target_pts, T_init, cfg: RegistrationConfig) -> Registration:
    """Fine registration: GICP of source (N, 3, source frame) onto target (M, 3, target frame) from T_init (see
    :meth:`GicpPair.align`)."""
    return GicpPair(source_pts, target_pts, cfg).align(T_init)
