"""How far the verifier's distortion refinement moves published closures, against the truth (SIMULATION).

    python bench/distortion_refinement.py --preset low_relief --seed 1 --config refine_always.yaml --save lr1.pkl
    python bench/distortion_refinement.py --load lr1.pkl lr1b.pkl ...

Runs ours on one simulated mission (evaluation/families.py's simulation, the evaluation config or ``--config``) and
records, for every closure the verifier publishes, its rigid best pose and the inputs and result of its distortion
refinement (verification/refine.py). Then, per mission, the mean error to the truth of the closures whose
refinement was used, for: the rigid pose; the refined pose; the refined pose only where its (shear, stretch) stand
out of their data covariance (times ``distortion_sigma_scale``^2) by Mahalanobis^2 > 4 / 9 (the rigid pose
elsewhere: ``verification.distortion_min_mahalanobis2``); those polished by GICP between the undistorted clouds
from the refined pose at the fine radius (``verification.distortion_polish``; the clouds here are the verifier's
surface and fit points, the detector uses the submaps' own). To see every refinement, record with
``distortion_min_mahalanobis2: 0`` and ``distortion_polish: false``.
"""
from __future__ import annotations

import argparse
import pickle
import tempfile
from pathlib import Path

import numpy as np

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.evaluation import load_evaluation_config
from bathy_lc_ros.detection import verify as V
from bathy_lc_ros.detection.registration import GicpPair
from bathy_lc_ros.verification.refine import undistort


def record(preset: str, seed: int, config: str | None) -> list[dict]:
    """Run the mission with the verifier instrumented; one dict per published closure (with its truth)."""
    from bathy_lc_ros.evaluation.families import simulate_one
    from bathy_lc_ros.evaluation.ground_truth import GroundTruth
    from bathy_lc_ros.pipeline import OfflinePipeline
    cur: dict = {}
    recs: list[dict] = []
    verify, refine = V.PairVerifier.verify, V.refine_with_distortion

    def verify_logged(self, s, t, *a, **k):
        cur.clear()
        v = verify(self, s, t, *a, **k)
        if v.closure is not None and "rf" in cur:
            recs.append(dict(cur, s=s.id, t=t.id, s_stamp=s.stamp_ns, t_stamp=t.stamp_ns,
                             best=v.best.reg.T_target_source, pub=v.closure.T_target_source))
        return v

    def refine_logged(tp, tn, sp, T, **kw):
        rf = refine(tp, tn, sp, T, **kw)
        cur.update(tp=np.asarray(tp, np.float32), sp=np.asarray(sp, np.float32), rf=rf)
        return rf

    V.PairVerifier.verify, V.refine_with_distortion = verify_logged, refine_logged
    try:
        cfg = load_evaluation_config(config)
        with tempfile.TemporaryDirectory() as tmp:
            bag, _meta, _ = simulate_one(preset, seed, Path(tmp), None)
            gt = GroundTruth.from_bag(bag, cfg.pipeline.topics.gt_odom)
            OfflinePipeline(cfg.pipeline).run(bag, None, progress=True)
    finally:
        V.PairVerifier.verify, V.refine_with_distortion = verify, refine
    for r in recs:
        r["T_true"] = gt.relative(r["t_stamp"], r["s_stamp"])
    return recs


def report(name: str, recs: list[dict], sigma_scale: float = 3.0, fine_m: float = 2.0) -> None:
    from bathy_lc_ros.config.detection import RegistrationConfig
    reg_cfg = RegistrationConfig()
    rows: dict[str, list] = {}
    m2s = []
    for r in recs:
        rf, T_true = r["rf"], r["T_true"]
        d = np.array([rf.shear, rf.stretch])
        cov = None if rf.distortion_cov is None else rf.distortion_cov * sigma_scale ** 2
        m2 = 0.0 if cov is None else float(d @ np.linalg.solve(cov, d))
        m2s.append(m2)
        tp, sp = r["tp"].astype(float), r["sp"].astype(float)
        pair = GicpPair(undistort(sp, rf.shear, rf.stretch), undistort(tp, rf.shear, rf.stretch), reg_cfg)
        polished = pair.align(rf.T_target_source, fine_m, full=False)
        T_pol = polished.T_target_source if polished.converged else rf.T_target_source
        err = {"rigid": geo.pose_error(r["best"], T_true), "refined": geo.pose_error(rf.T_target_source, T_true),
               "polished": geo.pose_error(T_pol, T_true)}
        for th in (4, 9):
            err[f"refined if m2>{th}"] = err["refined"] if m2 > th else err["rigid"]
            err[f"polished if m2>{th}"] = err["polished"] if m2 > th else err["rigid"]
        for k, e in err.items():
            rows.setdefault(k, []).append(e)
    if not m2s:
        print(f"### {name}: no refined closure")
        return
    print(f"### {name}: {len(m2s)} closures, (shear, stretch) Mahalanobis^2 median {np.median(m2s):.1f}")
    print(f"  {'pose':20s} {'mean m':>7s} {'mean deg':>8s} {'> 1 m':>6s} {'> 2 m':>6s} {'max m':>6s}")
    for k, v in rows.items():
        a = np.array(v)
        print(f"  {k:20s} {a[:, 0].mean():7.3f} {a[:, 1].mean():8.3f} {int((a[:, 0] > 1).sum()):6d} "
              f"{int((a[:, 0] > 2).sum()):6d} {a[:, 0].max():6.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="low_relief")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--config", default=None, help="evaluation / pipeline YAML")
    ap.add_argument("--save", default=None, help="write the records (pickle) here")
    ap.add_argument("--load", nargs="*", default=None, help="report these saved records instead of running")
    a = ap.parse_args(argv)
    if a.load:
        for path in a.load:
            with open(path, "rb") as f:
                report(Path(path).stem, pickle.load(f))
        return 0
    recs = record(a.preset, a.seed, a.config)
    if a.save:
        with open(a.save, "wb") as f:
            pickle.dump(recs, f)
    report(f"{a.preset} seed {a.seed}", recs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
