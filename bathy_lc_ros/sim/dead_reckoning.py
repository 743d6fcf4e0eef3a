"""INS/DVL dead reckoning integrated from the true vehicle velocity with the errors of :class:`DrConfig`.

DR starts exactly at the true pose (the ``odom`` frame coincides with the world at mission start). See
:class:`bathy_lc_ros.config.sim.DrConfig` for the error model; :func:`drift_statistics` measures the result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config.sim import DrConfig


@dataclass
class DeadReckoning:
    t: np.ndarray  # (K,) s
    xyz: np.ndarray  # (K, 3) DR position in odom
    rpy: np.ndarray  # (K, 3) DR roll, pitch, yaw
    v_body: np.ndarray  # (K, 3) DVL-measured body velocity (odometry twist)
    course_error: np.ndarray  # (K,) rad: bias + random walk (rotation applied to the integrated velocity)
    yaw_error: np.ndarray  # (K,) rad: random walk (reported orientation error)


def _rot2(v: np.ndarray, a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])


def simulate_dr(cfg: DrConfig, t: np.ndarray, xyz_gt: np.ndarray, rpy_gt: np.ndarray, v_world_gt: np.ndarray,
                v_body_gt: np.ndarray, rng: np.random.Generator) -> DeadReckoning:
    """Integrate DR on the time grid ``t`` (trapezoid) from the true state sampled on it."""
    K = len(t)
    if not cfg.enabled:
        z = np.zeros(K)
        return DeadReckoning(t, xyz_gt.copy(), rpy_gt.copy(), v_body_gt.copy(), z, z.copy())
    dt = np.diff(t)
    r_rw, r_vel, r_depth, r_att = rng.spawn(4)
    sig = math.radians(cfg.heading_rw_deg_per_sqrt_h) / 60.0  # rad / sqrt(s)
    rw = np.concatenate([[0.0], np.cumsum(r_rw.standard_normal(K - 1) * sig * np.sqrt(dt))])
    course_err = math.radians(cfg.heading_bias_deg) + rw
    if cfg.heading_deviation_deg:  # compass deviation: depends on the true course
        course = np.arctan2(v_world_gt[:, 1], v_world_gt[:, 0])
        course_err = course_err + math.radians(cfg.heading_deviation_deg) * np.sin(
            course + math.radians(cfg.heading_deviation_phase_deg))
    # DVL noise held per DVL sample.
    dvl_idx = np.floor((t - t[0]) * cfg.dvl_rate_hz).astype(np.int64)
    n_dvl = int(dvl_idx[-1]) + 1
    noise_b = r_vel.standard_normal((n_dvl, 3)) * cfg.velocity_noise_mps
    noise_b = noise_b[dvl_idx]
    yaw_dr = rpy_gt[:, 2] + rw
    v_xy = (1.0 + cfg.velocity_scale_error) * _rot2(v_world_gt[:, :2], course_err)
    v_xy += _rot2(noise_b[:, :2], yaw_dr) + np.asarray(cfg.velocity_bias_mps)[None, :]
    if cfg.current_error_mps:  # a mis-modelled tidal current, turning with time
        a = math.radians(cfg.current_phase_deg) + 2 * np.pi * (t - t[0]) / (cfg.current_period_h * 3600.0)
        v_xy += cfg.current_error_mps * np.column_stack([np.cos(a), np.sin(a)])
    xy = xyz_gt[0, :2] + np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (v_xy[1:] + v_xy[:-1]) * dt[:, None],
                                                                      axis=0)])
    tt = t - t[0]
    dz = (cfg.depth_drift_m_per_h * tt / 3600.0
          + cfg.tide_amplitude_m * np.sin(2 * np.pi * tt / (cfg.tide_period_h * 3600.0)))
    zn = r_depth.standard_normal(K) * cfg.depth_noise_m
    zn[0] = 0.0
    z = xyz_gt[:, 2] - dz + zn  # pressure depth too large by dz -> z too low
    att = r_att.standard_normal((K, 2)) * math.radians(cfg.attitude_noise_deg)
    att[0] = 0.0
    rpy = np.column_stack([rpy_gt[:, 0] + att[:, 0], rpy_gt[:, 1] + att[:, 1], yaw_dr])
    v_body = (1.0 + cfg.velocity_scale_error) * v_body_gt + noise_b
    return DeadReckoning(t, np.column_stack([xy, z]), rpy, v_body, course_err, rw)


def wrap_pi(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def drift_statistics(t: np.ndarray, xyz_gt: np.ndarray, yaw_gt: np.ndarray, xyz_dr: np.ndarray,
                     yaw_dr: np.ndarray) -> dict:
    """Position/heading error of DR against ground truth over the mission (metres, degrees)."""
    e = xyz_dr - xyz_gt
    eh = np.hypot(e[:, 0], e[:, 1])
    e3 = np.linalg.norm(e, axis=1)
    hd = np.degrees(np.abs(wrap_pi(yaw_dr - yaw_gt)))
    dist = float(np.sum(np.linalg.norm(np.diff(xyz_gt, axis=0), axis=1)))
    return {
        "distance_m": dist,
        "final_position_error_m": float(e3[-1]),
        "final_horizontal_error_m": float(eh[-1]),
        "max_position_error_m": float(e3.max()),
        "rms_position_error_m": float(np.sqrt(np.mean(e3 ** 2))),
        "final_depth_error_m": float(abs(e[-1, 2])),
        "max_depth_error_m": float(np.abs(e[:, 2]).max()),
        "final_heading_error_deg": float(hd[-1]),
        "max_heading_error_deg": float(hd.max()),
        "final_error_percent_of_distance": float(100.0 * e3[-1] / dist) if dist > 0 else 0.0,
    }
