"""SE(3)/SO(3) helpers (numpy only). Poses are 4x4 homogeneous matrices named ``T_<to>_<from>``.

Quaternions follow ROS order (x, y, z, w). Rotation vectors are axis * angle (radians).
"""
from __future__ import annotations

import numpy as np

ArrayLike = np.ndarray


def make_T(R: ArrayLike | None = None, t: ArrayLike | None = None) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a 3-vector translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv(T: ArrayLike) -> np.ndarray:
    """Inverse of a rigid transform (or a stack (..., 4, 4))."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: ArrayLike, P: ArrayLike) -> np.ndarray:
    """Apply T (4x4) to points P (N, 3) → (N, 3)."""
    P = np.asarray(P)
    return P @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]


def skew(v: ArrayLike) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices: skew(v) @ u = v x u."""
    v = np.asarray(v, dtype=float)
    if v.shape[-1:] != (3,):
        raise ValueError(f"skew: expected (..., 3), got {v.shape}")
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return K - np.swapaxes(K, -1, -2)


def so3_exp(w: ArrayLike) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3) + skew(w)
    K = skew(w / th)
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K


def so3_log(R: ArrayLike) -> np.ndarray:
    """Rotation vector of a rotation matrix."""
    R = np.asarray(R, dtype=float)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    if th < 1e-9:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if np.pi - th < 1e-6:
        # Near pi: axis from the symmetric part.
        M = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(M), 0.0, None))
        i = int(np.argmax(axis))
        axis = M[i] / axis[i]
        return axis / np.linalg.norm(axis) * th
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * th / (2.0 * np.sin(th))


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_R(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (REP 103 fixed-axis roll, pitch, yaw)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return rot_z(yaw) @ Ry @ Rx


def R_to_rpy(R: ArrayLike) -> np.ndarray:
    """Inverse of :func:`rpy_to_R` → (roll, pitch, yaw)."""
    R = np.asarray(R)
    pitch = np.arcsin(-np.clip(R[2, 0], -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def quat_to_R(q: ArrayLike) -> np.ndarray:
    """(x, y, z, w) quaternion(s) (..., 4) → rotation matrices (..., 3, 3); normalises; raises on a
    zero/non-finite quaternion (check batches with :func:`valid_quats` first)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion(s) must have shape (..., 4), got {q.shape}")
    n = np.linalg.norm(q, axis=-1)
    if not np.all(valid_quats(q, n)):
        bad = q.reshape(-1, 4)[~valid_quats(q, n).reshape(-1)][0]
        raise ValueError(f"invalid quaternion {bad.tolist()}: zero or non-finite norm")
    x, y, z, w = np.moveaxis(q / n[..., None], -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def valid_quats(q: ArrayLike, norm: ArrayLike | None = None) -> np.ndarray:
    """(..., 4) → (...) bool: finite components with a finite norm >= 1e-9 (what :func:`quat_to_R` accepts)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1) if norm is None else np.asarray(norm)
    return np.all(np.isfinite(q), axis=-1) & np.isfinite(n) & (n >= 1e-9)


def R_to_quat(R: ArrayLike) -> np.ndarray:
    """Rotation matrix → (x, y, z, w) quaternion with w >= 0."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def T_from_pose(position: ArrayLike, quat_xyzw: ArrayLike) -> np.ndarray:
    return make_T(quat_to_R(quat_xyzw), position)


def pose_from_T(T: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """→ (position (3,), quaternion xyzw (4,))."""
    T = np.asarray(T)
    return T[:3, 3].copy(), R_to_quat(T[:3, :3])


def interpolate_T(T0: ArrayLike, T1: ArrayLike, alpha: float) -> np.ndarray:
    """Pose between T0 (alpha=0) and T1 (alpha=1): linear translation, geodesic rotation."""
    T0, T1 = np.asarray(T0, dtype=float), np.asarray(T1, dtype=float)
    dR = T0[:3, :3].T @ T1[:3, :3]
    R = T0[:3, :3] @ so3_exp(alpha * so3_log(dR))
    t = (1.0 - alpha) * T0[:3, 3] + alpha * T1[:3, 3]
    return make_T(R, t)


def pose_error(T_est: ArrayLike, T_true: ArrayLike) -> tuple[float, float]:
    """(translation error in metres, rotation error in degrees) of T_est against T_true."""
    E = inv(T_true) @ np.asarray(T_est)
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.linalg.norm(so3_log(E[:3, :3]))))


def is_rigid(T: ArrayLike, tol: float = 1e-6) -> bool:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol
                and np.allclose(T[3], [0, 0, 0, 1], atol=tol))


def adjoint(T: ArrayLike) -> np.ndarray:
    """6x6 adjoint of T for tangent vectors ordered (x y z rotX rotY rotZ): T exp(xi) T^-1 = exp(Ad_T xi)."""
    T = np.asarray(T, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R
    A[:3, 3:] = skew(t) @ R
    return A


def se3_delta(T_a: ArrayLike, T_b: ArrayLike) -> np.ndarray:
    """(6,) local coordinates of T_b around T_a, order x y z rotX rotY rotZ (a right perturbation in a's frame:
    T_b ≈ T_a exp(delta)); translation R_a^T (t_b - t_a), rotation so3_log(R_a^T R_b)."""
    T_a, T_b = np.asarray(T_a, dtype=float), np.asarray(T_b, dtype=float)
    Ra = T_a[:3, :3]
    return np.concatenate([Ra.T @ (T_b[:3, 3] - T_a[:3, 3]), so3_log(Ra.T @ T_b[:3, :3])])
