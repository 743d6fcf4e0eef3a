"""How far along its weakest horizontal direction the seabed resolves a registration: a global check of the local
information.

The information (verification/information.py) is the curvature of the fit at its minimum. On seabed that varies
little along one direction (mega-scale glacial lineations, sand-wave crests) the fit is a long, flat valley with
small, noise-made dimples in it: the curvature of the dimple says 0.1-0.2 m while poses metres along the valley fit
as well within chance (measured on the `glacial` preset, seed 1: the five wrong closures lay along the lineations,
2.3-9.3 m off, and the truth fitted within 2.5 standard errors of each published pose). So the pose is moved along that
direction by growing shifts, both ways, and the point-to-plane fit compared point by point
(verification/fit.py ``paired_difference``, its z about standard normal when both fit alike): the *resolved*
distance is the first shift at which both ways fit worse beyond chance. The truth fits within chance of the best
pose, so it lies within that distance; not resolved within the largest shift, the registration cannot be trusted to
metres along that direction. The verifier's use of it (``unresolved``) is off by default: the map was better
with those closures than without them (docs/verification.md, check 5).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..geometry import make_T
from .fit import paired_difference, truncated_squares
from .surface import Surface


class ShiftResolution(NamedTuple):
    direction: np.ndarray  # (3,) unit level vector in the target frame along which the source was moved
    resolved_m: float  # first tested shift at which both signs fit worse by >= min_z standard errors; inf: none
    z: np.ndarray  # (k,) per shift tested (up to the resolving one): the smaller z of the two signs


def weakest_horizontal_direction(covariance: np.ndarray) -> np.ndarray:
    """(2,) unit eigenvector of the largest eigenvalue of the x-y block of a (6, 6) pose covariance."""
    C = np.asarray(covariance, dtype=float)[:2, :2]
    _w, V = np.linalg.eigh(0.5 * (C + C.T))
    return V[:, 1]


def shift_resolution(surface: Surface, source_points: np.ndarray, T_target_source: np.ndarray,
                     direction: np.ndarray, shifts_m=(1.0, 2.0, 3.0, 4.0, 6.0), min_z: float = 3.0,
                     tau: float = 1.0, max_dist: float = 3.0, cluster_m: float = 10.0,
                     up_target: np.ndarray | None = None) -> ShiftResolution:
    """Resolved distance of ``T_target_source`` along ``direction`` ((2,), source frame): for each of ``shifts_m``
    (ascending) the source points (N, 3, source frame) are fitted at the pose moved by +-shift along it, and compared
    with the fit at the pose itself; stops at the first shift where both signs are worse by ``min_z``.

    The shift is level: ``direction`` turned into the target frame and made perpendicular to ``up_target`` (3,), the
    world's up in the target frame (submap frames carry the vehicle's roll and pitch; None: the target's z). A
    shift with a vertical part would be resolved by the depth offset it adds, not by the relief."""
    T = np.asarray(T_target_source, dtype=float)
    up = np.array([0.0, 0.0, 1.0]) if up_target is None else np.asarray(up_target, dtype=float)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    u = np.asarray(direction, dtype=float)[:2]
    w = T[:3, :3] @ np.r_[u, 0.0]
    w = w - (w @ up) * up
    w = w / max(float(np.linalg.norm(w)), 1e-12)
    P = np.asarray(source_points, dtype=float)
    e0 = truncated_squares(surface, P, T, tau, max_dist)
    zs: list[float] = []
    for r in sorted(shifts_m):
        z = float(np.minimum(*(paired_difference(e0, truncated_squares(
            surface, P, make_T(t=sign * r * w) @ T, tau, max_dist), P, cluster_m).z for sign in (1.0, -1.0))))
        zs.append(z)
        if z >= min_z:  # nan (no common overlap) never resolves
            return ShiftResolution(w, float(r), np.array(zs))
    return ShiftResolution(w, math.inf, np.array(zs))
