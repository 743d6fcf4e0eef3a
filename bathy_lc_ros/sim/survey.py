"""Survey path and vehicle motion: lawn-mower lines + revisit (crossing) lines joined by Dubins turns.

The horizontal path is a chain of exact primitives (straight lines and circular arcs), sampled in closed form
at any arc length, so ground truth is exact. The vehicle moves at constant speed; in altitude mode it follows a
Gaussian-smoothed seabed profile at the set altitude (pitch follows the climb angle), in depth mode it holds
depth. Roll, pitch and yaw carry small oscillations (sea state / control loops; yaw about the course = crab).
Pose convention: ``T_world_base`` with R = Rz(yaw) Ry(pitch) Rx(roll) (REP 103; positive pitch = nose down).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..config.base import ConfigError
from ..config.sim import SurveyConfig

TWO_PI = 2.0 * math.pi


@dataclass
class Segment:
    """Straight (``radius == 0``) or arc (turn direction ``turn`` +1 left / -1 right) of the horizontal path."""

    kind: str  # "line" | "arc"
    start: np.ndarray  # (2,) start point
    heading: float  # heading at the start (ENU yaw, rad)
    length: float
    line_id: int = -1  # survey line index, -1 for turns/transits
    revisit: bool = False
    radius: float = 0.0
    turn: int = 0

    def center(self) -> np.ndarray:
        n = np.array([-math.sin(self.heading), math.cos(self.heading)])
        return self.start + self.turn * self.radius * n

    def end(self) -> tuple[np.ndarray, float]:
        xy, yaw = self.sample(np.array([self.length]))
        return xy[0], float(yaw[0])

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 2) and headings (N,) at local arc lengths ``u``."""
        u = np.asarray(u, dtype=float)
        if self.kind == "line":
            c, s = math.cos(self.heading), math.sin(self.heading)
            return self.start + u[:, None] * np.array([c, s]), np.full(u.shape, self.heading)
        yaw = self.heading + self.turn * u / self.radius
        c = self.center()
        xy = c[None, :] + self.turn * self.radius * np.stack([np.sin(yaw), -np.cos(yaw)], axis=1)
        return xy, yaw


def _wrap2pi(a: float) -> float:
    return a % TWO_PI


def dubins_csc(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, radius: float) -> list[Segment]:
    """Shortest of the four curve-straight-curve Dubins words (LSL, RSR, LSR, RSL) from (p0, h0) to (p1, h1)."""
    best: tuple[float, list[Segment]] | None = None
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    for a in (1, -1):
        for b in (1, -1):
            c0 = p0 + a * radius * np.array([-math.sin(h0), math.cos(h0)])
            c1 = p1 + b * radius * np.array([-math.sin(h1), math.cos(h1)])
            D = c1 - c0
            d = float(np.hypot(*D))
            alpha = math.atan2(D[1], D[0])
            if a == b:
                theta, ell = alpha, d
            else:
                if d < 2 * radius:
                    continue
                theta = alpha + a * math.asin(2 * radius / d)
                ell = math.sqrt(max(d * d - 4 * radius * radius, 0.0))
            d0 = _wrap2pi(a * (theta - h0))
            d1 = _wrap2pi(b * (h1 - theta))
            total = radius * (d0 + d1) + ell
            if best is None or total < best[0] - 1e-9:
                segs = []
                arc0 = Segment("arc", p0.copy(), h0, radius * d0, radius=radius, turn=a)
                if arc0.length > 1e-9:
                    segs.append(arc0)
                q0, _ = arc0.end() if arc0.length > 1e-9 else (p0.copy(), h0)
                if ell > 1e-9:
                    segs.append(Segment("line", q0, theta, ell))
                q1 = q0 + ell * np.array([math.cos(theta), math.sin(theta)])
                if radius * d1 > 1e-9:
                    segs.append(Segment("arc", q1, theta, radius * d1, radius=radius, turn=b))
                best = (total, segs)
    if best is None:  # pragma: no cover - same-side words always exist
        raise ValueError("no Dubins path")
    return best[1]


class Path2D:
    """Chain of segments with vectorised sampling by arc length."""

    def __init__(self, segments: list[Segment]):
        self.segments = [s for s in segments if s.length > 1e-9]
        self.cum = np.concatenate([[0.0], np.cumsum([s.length for s in self.segments])])

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (N, 2), yaw (N,), segment index (N,)) at path arc lengths ``s`` (clipped to the path)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.segments) - 1)
        xy = np.empty((s.size, 2))
        yaw = np.empty(s.size)
        for i in np.unique(k):
            m = k == i
            seg = self.segments[i]
            xy[m], yaw[m] = seg.sample(s[m] - self.cum[i])
        return xy, np.unwrap(yaw) if s.size > 1 else yaw, k

    def segment_tags(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([s.line_id for s in self.segments], dtype=np.int64),
                np.array([s.revisit for s in self.segments], dtype=bool))


@dataclass
class SurveyPlan:
    path: Path2D
    line_spacing_m: float
    swath_width_m: float
    num_lines: int
    num_revisit_lines: int
    rect: tuple[np.ndarray, np.ndarray, float, float]  # origin, (e, n) axes, length, width of the lawn-mower
    revisit_segments: list[tuple[np.ndarray, np.ndarray]]


def shifted_plan(plan: SurveyPlan, d: np.ndarray) -> SurveyPlan:
    """``plan`` translated by the horizontal vector ``d`` (lines, turns, rectangle and revisit lines)."""
    d = np.asarray(d, dtype=float)
    segs = [dataclasses.replace(s, start=s.start + d) for s in plan.path.segments]
    origin, axes, L, W = plan.rect
    return dataclasses.replace(plan, path=Path2D(segs), rect=(origin + d, axes, L, W),
                               revisit_segments=[(p + d, q + d) for p, q in plan.revisit_segments])


def nominal_swath_width(altitude_m: float, swath_deg: float) -> float:
    return 2.0 * altitude_m * math.tan(math.radians(swath_deg) / 2.0)


def plan_survey(cfg: SurveyConfig, swath_deg: float, planning_altitude_m: float | None = None,
                line_offset_m: float = 0.0) -> SurveyPlan:
    """Lawn-mower + revisit lines in the horizontal plane (starts at the origin).

    The line spacing comes from the nominal swath width at ``planning_altitude_m`` (default: the altitude in
    altitude mode; depth mode passes the expected altitude over the mean seabed). ``line_offset_m``: the whole
    plan shifted that far to the left of the line heading (a repeat survey; it then starts at offset * n).
    """
    alt = planning_altitude_m if planning_altitude_m is not None else cfg.altitude_m
    sw = nominal_swath_width(max(alt, 1.0), swath_deg)
    spacing = cfg.line_spacing_m if cfg.line_spacing_m > 0 else sw * (1.0 - cfg.overlap)
    psi = math.radians(cfg.line_heading_deg)
    e = np.array([math.cos(psi), math.sin(psi)])
    n = np.array([-math.sin(psi), math.cos(psi)])
    L = cfg.line_length_m
    R = cfg.turn_radius_m
    segs: list[Segment] = []
    pose: tuple[np.ndarray, float] | None = None
    for i in range(cfg.num_lines):
        a = i * spacing * n
        if i % 2 == 0:
            p, h = a, psi
        else:
            p, h = a + L * e, psi + math.pi
        if pose is not None:
            segs += dubins_csc(pose[0], pose[1], p, h, R)
        segs.append(Segment("line", p, h, L, line_id=i))
        pose = segs[-1].end()
    # Revisit lines across the rectangle covered by the swaths.
    W = (cfg.num_lines - 1) * spacing
    lo_n, hi_n = -0.5 * sw, W + 0.5 * sw
    centre = 0.5 * L * e + 0.5 * (lo_n + hi_n) * n
    rev_segments = []
    th = psi + math.radians(cfg.revisit_angle_deg)
    d = np.array([math.cos(th), math.sin(th)])
    perp = np.array([-d[1], d[0]])
    m = cfg.num_revisit_lines
    for k in range(m):
        frac = 0.0 if m == 1 else (k / (m - 1) - 0.5) * cfg.revisit_spread
        span = abs(np.dot(perp, e)) * L + abs(np.dot(perp, n)) * (hi_n - lo_n)
        c = centre + frac * span * perp
        # Clip the infinite line c + t d to the rectangle [0, L] x [lo_n, hi_n] in (e, n) coordinates.
        ce, cn = float(np.dot(c, e)), float(np.dot(c, n))
        de, dn = float(np.dot(d, e)), float(np.dot(d, n))
        t_lo, t_hi = -np.inf, np.inf
        for cc, dd, lo, hi in ((ce, de, 0.0, L), (cn, dn, lo_n, hi_n)):
            if abs(dd) < 1e-12:
                if not (lo <= cc <= hi):
                    t_lo, t_hi = 1.0, 0.0
                continue
            t1, t2 = sorted(((lo - cc) / dd, (hi - cc) / dd))
            t_lo, t_hi = max(t_lo, t1), min(t_hi, t2)
        if t_hi - t_lo < 1.0:
            raise ConfigError("survey.revisit_angle_deg/revisit_spread: a revisit line misses the survey area")
        a_pt = c + (t_lo - cfg.revisit_extension_m) * d
        b_pt = c + (t_hi + cfg.revisit_extension_m) * d
        # Run it in whichever direction is the shorter transit from where the vehicle is.
        opts = []
        for p, q in ((a_pt, b_pt), (b_pt, a_pt)):
            h = math.atan2(*(q - p)[::-1])
            tr = dubins_csc(pose[0], pose[1], p, h, R)
            opts.append((sum(s.length for s in tr), tr, p, q, h))
        _, tr, p, q, h = min(opts, key=lambda o: o[0])
        segs += tr
        segs.append(Segment("line", p, h, float(np.hypot(*(q - p))), line_id=cfg.num_lines + k, revisit=True))
        rev_segments.append((p, q))
        pose = segs[-1].end()
    plan = SurveyPlan(Path2D(segs), spacing, sw, cfg.num_lines, m, (np.zeros(2), np.stack([e, n]), L, W),
                      rev_segments)
    return shifted_plan(plan, line_offset_m * n) if line_offset_m else plan


def rpy_to_R_batch(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    R = np.empty(np.shape(roll) + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def poses_from_state(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    T = np.zeros((len(xyz), 4, 4))
    T[:, :3, :3] = rpy_to_R_batch(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    T[:, :3, 3] = xyz
    T[:, 3, 3] = 1.0
    return T


class VehicleMotion:
    """Exact vehicle state as a function of mission time t (s): position, attitude, world velocity."""

    def __init__(self, cfg: SurveyConfig, plan: SurveyPlan, terrain, rng: np.random.Generator):
        self.cfg = cfg
        self.plan = plan
        self.speed = cfg.speed_mps
        self.duration = plan.path.length / self.speed
        self._phases = rng.uniform(0, TWO_PI, 6)
        self._periods = np.array([cfg.roll_period_s, cfg.pitch_period_s, 23.0]) * rng.uniform(0.9, 1.1, 3)
        # Depth profile on a 1 m arc-length grid.
        ds = 1.0
        self._s = np.arange(0.0, plan.path.length + ds, ds)
        xy, _, _ = plan.path.sample(self._s)
        seabed = terrain.height(xy[:, 0], xy[:, 1])
        if cfg.mode == "altitude":
            z = gaussian_filter1d(seabed, cfg.follow_smoothing_m / ds, mode="nearest") + cfg.altitude_m
            if cfg.min_depth_m > 0.0 and z.max() > -cfg.min_depth_m:  # the depth envelope: hold min_depth_m
                z = np.minimum(gaussian_filter1d(np.minimum(z, -cfg.min_depth_m), 0.25 * cfg.follow_smoothing_m / ds,
                                                 mode="nearest"), -cfg.min_depth_m)
                alt = z - seabed
                if alt.min() < cfg.min_altitude_m:
                    i = int(np.argmin(alt))
                    raise ConfigError(f"survey.min_depth_m: {cfg.min_depth_m:g} m puts the vehicle {alt.min():.1f} m "
                                      f"above the seabed at ({xy[i, 0]:.0f}, {xy[i, 1]:.0f}) (min_altitude_m "
                                      f"{cfg.min_altitude_m:g}); the seabed is too shallow to survey")
            if z.max() > 0.0:
                i = int(np.argmax(z))
                raise ConfigError(f"survey.altitude_m: {cfg.altitude_m:g} m puts the vehicle {z.max():.1f} m above "
                                  f"the sea surface at ({xy[i, 0]:.0f}, {xy[i, 1]:.0f}) (seabed {-seabed[i]:.1f} m "
                                  f"deep); lower the altitude, deepen terrain.mean_depth_m or set survey.min_depth_m")
        else:
            z = np.full_like(seabed, -cfg.depth_m)
            alt = z - seabed
            if alt.min() < cfg.min_altitude_m:
                i = int(np.argmin(alt))
                raise ConfigError(f"survey.depth_m: {cfg.depth_m} m puts the vehicle {alt.min():.1f} m above the "
                                  f"seabed at ({xy[i, 0]:.0f}, {xy[i, 1]:.0f}) (min_altitude_m {cfg.min_altitude_m})")
        self._z = z
        self._dzds = np.gradient(z, ds)
        self.altitude_min_m = float((z - seabed).min())
        self.altitude_max_m = float((z - seabed).max())

    def state(self, t: np.ndarray):
        """(xyz (N, 3), rpy (N, 3), v_world (N, 3), segment index (N,)) at mission times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        s = np.clip(t * self.speed, 0.0, self.plan.path.length)
        xy, course, k = self.plan.path.sample(s)
        z = np.interp(s, self._s, self._z)
        dzds = np.interp(s, self._s, self._dzds)
        c = self.cfg
        ph, P = self._phases, self._periods
        w = TWO_PI * t[:, None] / P[None, :] + ph[None, :3]
        roll = math.radians(c.roll_amplitude_deg) * (0.8 * np.sin(w[:, 0]) + 0.2 * np.sin(2.3 * w[:, 0] + ph[3]))
        pitch = -np.arctan(dzds) + math.radians(c.pitch_amplitude_deg) * (
            0.8 * np.sin(w[:, 1]) + 0.2 * np.sin(1.7 * w[:, 1] + ph[4]))
        yaw = course + math.radians(c.yaw_amplitude_deg) * np.sin(w[:, 2])
        xyz = np.column_stack([xy, z])
        v = np.column_stack([self.speed * np.cos(course), self.speed * np.sin(course), self.speed * dzds])
        # Times outside [0, duration] clamp to the path ends (position), the oscillations keep running.
        return xyz, np.column_stack([roll, pitch, yaw]), v, k

    def poses(self, t: np.ndarray) -> np.ndarray:
        xyz, rpy, _, _ = self.state(t)
        return poses_from_state(xyz, rpy)
