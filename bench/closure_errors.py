"""Where the kept closures of one simulated mission err: direction against a seabed axis, and what the fit knew.

    python bench/closure_errors.py --preset glacial --seed 1 --axis-deg 60

Runs ours (evaluation/families.py's simulation, the evaluation config) and prints, per closure the back-end kept:
its error to the truth (horizontal m, yaw deg), the error's direction against ``--axis-deg`` (ENU yaw of the seabed's
weak axis: lineations' ice flow, sand-wave crests, a trench; -90..90, 0 = along it), the published sigma along
the error, the data-only sigma along it (point-to-plane information at the published pose, no model error, no
scaling), the weakest effective slope (verification/information.py) and the distances at which level shifts along
and across the weakest direction fit worse beyond chance (verification/resolution.py; inf: not within the largest
shift: along inf, across finite is a valley, the case ``verification.resolution_min_z: 3`` rejects; the verifier
tests the clouds undistorted by its refinement, this the recorded ones), and the error to the *rigid truth*
(evaluation/rigid_truth.py: the best rigid fit of the truly placed points; where it differs from the anchors'
truth by metres, DR's distortion within the submaps, not the registration, put the closure off), and the error
of the closure re-expressed between the vehicle poses at the pings nearest its overlap's centroid in each submap,
against GT at those times (docs/verification.md: tied to the overlap's times, not adopted). SIMULATION.
"""
from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bathy_lc_ros.config.evaluation import load_evaluation_config
from bathy_lc_ros.evaluation.families import simulate_one
from bathy_lc_ros.evaluation.rigid_truth import rigid_truth
from bathy_lc_ros.evaluation.protocol_online import run_online_protocol
from bathy_lc_ros.geometry import inv, pose_error, se3_delta, transform_points
from bathy_lc_ros.verification.information import constraint_information
from bathy_lc_ros.verification.resolution import shift_resolution, weakest_horizontal_direction
from bathy_lc_ros.verification.surface import build_surface


def sigma_along(C: np.ndarray, u: np.ndarray) -> float:
    """sqrt(u^T C u) for the (2, 2) block ``C`` and a unit vector ``u``."""
    return math.sqrt(max(float(u @ C @ u), 0.0))


def overlap_times_error(lc, s, t, dr, gt, overlap_m: float = 2.0) -> float:
    """Horizontal error (m) of ``lc`` re-expressed between the DR poses at the pings (of each submap's window)
    nearest its overlap's centroid, against GT at those two stamps."""
    Ps, Pt = np.asarray(s.points, dtype=float), np.asarray(t.points, dtype=float)
    d, _ = cKDTree(Pt).query(transform_points(lc.T_target_source, Ps))
    c_s = Ps[d < overlap_m].mean(axis=0)
    c_t = transform_points(lc.T_target_source, c_s[None])[0]

    def nearest(sm, c):  # (stamp, T_submap_base) of the window's ping nearest c in xy
        m = (dr.stamps_ns >= sm.first_ping_stamp_ns) & (dr.stamps_ns <= sm.last_ping_stamp_ns)
        T_sub_base = inv(sm.T_odom_submap) @ dr.poses[m]
        k = int(np.argmin(np.hypot(*(T_sub_base[:, :2, 3] - c[:2]).T)))
        return int(dr.stamps_ns[m][k]), T_sub_base[k]

    (st_s, T_s_b), (st_t, T_t_b) = nearest(s, c_s), nearest(t, c_t)
    return pose_error(inv(T_t_b) @ lc.T_target_source @ T_s_b, gt.relative(st_t, st_s))[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="glacial")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--axis-deg", type=float, default=60.0, help="ENU yaw of the seabed's weak axis")
    ap.add_argument("--config", type=Path, help="EvaluationConfig YAML")
    a = ap.parse_args(argv)
    cfg = load_evaluation_config(a.config)
    v = cfg.pipeline.detection.verification
    with tempfile.TemporaryDirectory(prefix="closure_errors_") as tmp:
        sim = simulate_one(a.preset, a.seed, Path(tmp))
        r = run_online_protocol(sim[0], cfg, None, False, method="ours")
    by_id = {s.id: s for s in r.pipeline.submaps}
    print(f"{a.preset} seed {a.seed} (SIMULATION): {len(r.pipeline.closures)} kept closures; axis {a.axis_deg:.0f} deg")
    print("source target  err_m  yaw_deg  dir_vs_axis_deg  sigma_pub_m  sigma_data_m  weakest_slope  along_m  across_m"
          "  rigid_err_m  rigid_vs_anchor_m  overlap_times_err_m")
    for lc in r.pipeline.closures:
        s, t = by_id[lc.source_id], by_id[lc.target_id]
        T_true = r.gt.relative(t.stamp_ns, s.stamp_ns)
        d = se3_delta(lc.T_target_source, T_true)  # source frame, the covariance's convention
        e = float(np.linalg.norm(d[:2]))
        u = d[:2] / max(e, 1e-9)
        yaw_w = math.atan2(s.T_odom_submap[1, 0], s.T_odom_submap[0, 0])  # source frame -> world (DR heading)
        rel = (math.degrees(math.atan2(u[1], u[0]) + yaw_w) - a.axis_deg + 90.0) % 180.0 - 90.0
        surface, Pfit = build_surface(np.asarray(t.points, dtype=float)), np.asarray(s.points, dtype=float)[::2]
        info = constraint_information(surface, Pfit, lc.T_target_source, max_dist=v.fit_max_dist_m, tau=v.fit_tau_m,
                                      min_effective_slope=0.0)
        w = weakest_horizontal_direction(info.data_covariance)
        res = [shift_resolution(surface, Pfit, lc.T_target_source, dirn, v.resolution_shifts_m,
                                v.resolution_min_z or 3.0, v.fit_tau_m, v.fit_max_dist_m, v.cluster_m,
                                np.asarray(t.T_odom_submap)[2, :3]).resolved_m
               for dirn in (w, np.array([-w[1], w[0]]))]
        T_rigid = rigid_truth(s, t, r.pipeline.dr, r.gt.traj).T_target_source
        rigid = (pose_error(lc.T_target_source, T_rigid)[0], pose_error(T_rigid, T_true)[0])
        print(f"{lc.source_id:6d} {lc.target_id:6d}  {e:5.2f}  {math.degrees(abs(d[5])):7.2f}  {rel:15.1f}  "
              f"{sigma_along(np.asarray(lc.covariance)[:2, :2], u):11.2f}  "
              f"{sigma_along(info.covariance[:2, :2], u):12.2f}  {info.effective_slopes[0]:13.4f}  {res[0]:7.1f}  "
              f"{res[1]:8.1f}  {rigid[0]:11.2f}  {rigid[1]:17.2f}  "
              f"{overlap_times_error(lc, s, t, r.pipeline.dr, r.gt):19.2f}"
              + ("" if e <= 2.0 and math.degrees(abs(d[5])) <= 2.0 else "  (outside 2 m / 2 deg)"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
