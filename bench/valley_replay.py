"""What the back-end makes of closures that lie in a valley of the fit (verification/resolution.py): replayed as
published, without them, and with more sigma along the valley.

    python bench/backend_replay.py record --presets glacial --seeds 1,2 --out out/replay
    python bench/valley_replay.py --runs out/replay [--inflate-m 3,10]

For every recorded offered closure, the resolution test of the verifier (``PairVerifier.unresolved``: level shifts
along the weakest direction of the rigid data-only information, the clouds undistorted by the closure's recorded
shear and stretch) says whether it lies in a valley; the recording is then replayed through the back-end alone
(``backend_replay.replay_one``) per variant, and the ATE printed. SIMULATION.
"""
from __future__ import annotations

import argparse
import dataclasses
import pickle
from pathlib import Path

import numpy as np

from backend_replay import replay_one
from bathy_lc_ros.config.base import from_dict
from bathy_lc_ros.config.evaluation import EvaluationConfig
from bathy_lc_ros.detection.verify import PairVerifier
from bathy_lc_ros.evaluation.ground_truth import GroundTruth
from bathy_lc_ros.geometry import pose_error
from bathy_lc_ros.verification.refine import undistort
from bathy_lc_ros.verification.resolution import weakest_horizontal_direction
from bathy_lc_ros.verification.surface import build_surface


def valley_flags(rec: dict, cfg: EvaluationConfig) -> list[tuple[bool, np.ndarray, bool]]:
    """Per offered closure: (in a valley, its weakest horizontal direction (2,) source frame, within 2 m / 2 deg)."""
    det = cfg.pipeline.detection
    verifier = PairVerifier(dataclasses.replace(det, verification=dataclasses.replace(
        det.verification, resolution_min_z=det.verification.resolution_min_z or 3.0)))
    gt, by_id = GroundTruth(rec["gt"]), {s.id: s for s in rec["submaps"]}
    out = []
    for lc in rec["offered"]:
        s, t = by_id[lc.source_id], by_id[lc.target_id]
        Pt, Pfit = np.asarray(t.points, dtype=float), np.asarray(s.points, dtype=float)[::2]
        if lc.distortion is not None:
            Pt, Pfit = undistort(Pt, *lc.distortion), undistort(Pfit, *lc.distortion)
        surface, T = build_surface(Pt), np.asarray(lc.T_target_source, dtype=float)
        info = verifier.information(surface, Pfit, T)
        err_m, err_deg = pose_error(T, gt.relative(t.stamp_ns, s.stamp_ns))
        out.append((verifier.unresolved(t, surface, Pfit, T, info), weakest_horizontal_direction(info.data_covariance),
                    err_m <= 2.0 and err_deg <= 2.0))
    return out


def inflated(lc, u: np.ndarray, sigma_m: float):
    """``lc`` with ``sigma_m`` squared added to its covariance along ``u`` (2,), source frame."""
    C = np.array(lc.covariance, dtype=float)
    C[:2, :2] += sigma_m ** 2 * np.outer(u, u)
    return dataclasses.replace(lc, covariance=C)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True, help="recordings of bench/backend_replay.py record")
    ap.add_argument("--inflate-m", default="3,10", help="extra sigmas along the valley, comma-separated (m)")
    a = ap.parse_args(argv)
    paths = sorted(p for p in a.runs.glob("*.pkl") if not p.name.endswith(".distortion.pkl"))
    if not paths:
        raise SystemExit(f"{a.runs}: no recordings (*.pkl); run `python bench/backend_replay.py record` first")
    for path in paths:
        rec = pickle.loads(path.read_bytes())
        cfg = from_dict(EvaluationConfig, rec["config"])
        flags = valley_flags(rec, cfg)
        offered = list(rec["offered"])
        print(f"{path.stem} (SIMULATION): {len(offered)} offered, {sum(f[0] for f in flags)} in a valley "
              f"({sum(f[0] and not f[2] for f in flags)} outside 2 m / 2 deg), "
              f"{sum(not f[0] and not f[2] for f in flags)} outside elsewhere; ATE DR {rec['ate_dr_m']:.2f} m")
        variants = {"as published": offered, "valley dropped": [lc for lc, f in zip(offered, flags) if not f[0]]}
        for sigma in (float(x) for x in a.inflate_m.split(",") if x.strip()):
            variants[f"valley +{sigma:g} m along"] = [inflated(lc, f[1], sigma) if f[0] else lc
                                                      for lc, f in zip(offered, flags)]
        for name, closures in variants.items():
            r = replay_one(rec, cfg.pipeline.backend, cfg.pipeline.drift, cfg.pipeline.submaps.radius_m, closures)
            print(f"  {name:22s} ATE {r['ate_m']:6.2f} m, kept {r['kept']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
