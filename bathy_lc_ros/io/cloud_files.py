"""Point-cloud files for `bathy-lc match`: .npy, .xyz/.txt/.csv (x y z per line), .pcd/.ply (open3d)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

SUFFIXES = (".npy", ".xyz", ".txt", ".csv", ".pcd", ".ply")


class CloudFileError(ValueError):
    """A point-cloud file cannot be read; the message names the file and the problem."""


def read_cloud(path: str | Path) -> np.ndarray:
    """(N, 3) float64 points of a file; NaN/Inf rows are dropped; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise CloudFileError(f"point-cloud file not found: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            P = np.load(path, allow_pickle=False)
        elif suffix in (".xyz", ".txt", ".csv"):
            text = path.read_text().replace(",", " ")
            P = np.loadtxt(text.splitlines(), ndmin=2, comments="#")
        elif suffix in (".pcd", ".ply"):
            import open3d as o3d
            P = np.asarray(o3d.io.read_point_cloud(str(path)).points)
        else:
            raise CloudFileError(f"{path}: unsupported extension '{suffix}' (use one of {', '.join(SUFFIXES)})")
    except CloudFileError:
        raise
    except Exception as exc:
        raise CloudFileError(f"{path}: cannot read point cloud ({type(exc).__name__}: {exc})") from None
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] < 3:
        raise CloudFileError(f"{path}: expected N x 3 (or more) columns, got shape {P.shape}")
    P = P[:, :3]
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 100:
        raise CloudFileError(f"{path}: only {len(P)} finite points (need at least 100)")
    return P


def read_pose(path: str | Path) -> np.ndarray:
    """A 4x4 pose from a text file (16 numbers, row-major) or .npy."""
    from .. import geometry as geo

    path = Path(path)
    if not path.is_file():
        raise CloudFileError(f"pose file not found: {path}")
    try:
        T = np.load(path, allow_pickle=False) if path.suffix == ".npy" else np.loadtxt(path)
    except Exception as exc:
        raise CloudFileError(f"{path}: cannot read pose ({exc})") from None
    T = np.asarray(T, dtype=float).reshape(-1)
    if T.size != 16:
        raise CloudFileError(f"{path}: a pose needs 16 numbers (4x4 row-major), got {T.size}")
    T = T.reshape(4, 4)
    if not geo.is_rigid(T, tol=1e-4):
        raise CloudFileError(f"{path}: not a rigid transform")
    return T
