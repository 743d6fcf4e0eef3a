"""Pose-graph back-end against synthetic ground truth (seeded)."""
from __future__ import annotations

import logging

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.backend import PoseGraph, from_gtsam_cov, to_gtsam_cov
from bathy_lc_ros.config.backend import BackendConfig
from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.types import LoopClosure, Trajectory

NS = 1_000_000_000
SPACING, PER_LAP = 25, 32  # submap every 25 m on a 200 m square
WALK = BackendConfig(dr_residual_fraction=1.0)  # the DR factors' random walk = the drift model's, as without a bias
CLOSURE_COV = np.diag([0.1 ** 2, 0.1 ** 2, 0.05 ** 2] + [np.radians(0.2) ** 2] * 3)


def simulate(seed=0, side=200.0, laps=4, bias_deg_per_m=0.002, rw_deg=0.01, scale=0.001):
    """1 m-step truth (square, left turns, gentle depth) and DR with gyro bias, heading random walk, scale."""
    rng = np.random.default_rng(seed)
    n = int(side * 4 * laps)
    s = np.arange(n + 1, dtype=float)
    psi = np.pi / 2 * np.floor(s / side)
    psi_dr = psi + np.radians(bias_deg_per_m) * s + np.r_[0.0, np.cumsum(rng.normal(0, np.radians(rw_deg), n))]
    z = 0.5 * np.sin(s / 50.0)

    def poses(psi, sc, z):
        xy = np.vstack([[0.0, 0.0], np.cumsum(np.c_[np.cos(psi[:-1]), np.sin(psi[:-1])] * sc, axis=0)])
        return np.array([geo.make_T(geo.rot_z(p), [x, y, h]) for (x, y), p, h in zip(xy, psi, z)])

    return s, poses(psi, 1.0, z), poses(psi_dr, 1.0 + scale, z + rng.normal(0, 0.02, n + 1))


def closure(src, tgt, T_target_source, cov=CLOSURE_COV, stamps=None):
    ss, st = stamps if stamps is not None else (0, 0)
    return LoopClosure(src, tgt, ss, st, T_target_source, cov, 100, 0.0, 0.0)


def ate(T_est, T_true):
    """RMS position error after anchoring the truth on the first pose."""
    T_anchor = T_est[0] @ geo.inv(T_true[0])
    return float(np.sqrt(np.mean(np.sum(((T_anchor @ T_true)[:, :3, 3] - T_est[:, :3, 3]) ** 2, axis=1))))


def as_array(poses: dict) -> np.ndarray:
    return np.array([poses[k] for k in sorted(poses)])


@pytest.fixture(scope="module")
def sim():
    s, T_true, T_dr = simulate()
    return s, T_true, T_dr, np.arange(0, len(s), SPACING)


def run_square(sim, cfg=None, wrong=None):
    """Submaps in order; closures to the previous lap, odd ones delivered 3 submaps late; optional wrong one."""
    s, T_true, T_dr, idx = sim
    pg = PoseGraph(cfg)
    pending = {}
    for k, i in enumerate(idx):
        pg.add_submap(k, int(i) * NS, T_dr[i], travelled_m=float(s[i]))
        if k >= PER_LAP:
            j = idx[k - PER_LAP]
            lc = closure(k, k - PER_LAP, geo.inv(T_true[j]) @ T_true[i], stamps=(int(i) * NS, int(j) * NS))
            pending.setdefault(k + 3 * (k % 2), []).append(lc)
        for lc in pending.pop(k, []):
            assert pg.add_loop_closure(lc)
        if wrong is not None and k == wrong[0]:
            i, j = idx[wrong[0]], idx[wrong[1]]
            T_target_source = geo.inv(T_true[j]) @ T_true[i] @ geo.make_T(t=[20.0, 0.0, 0.0])
            pg.add_loop_closure(closure(wrong[0], wrong[1], T_target_source, stamps=(int(i) * NS, int(j) * NS)))
    for lc in (lc for lcs in pending.values() for lc in lcs):
        assert pg.add_loop_closure(lc)
    return pg


@pytest.fixture(scope="module")
def square_default(sim):
    return run_square(sim)


def test_config_defaults_and_ranges():
    from bathy_lc_ros.config.drift import DriftConfig

    cfg = from_dict(BackendConfig, {})
    drift = from_dict(DriftConfig, {})
    assert cfg.robust_kernel == "cauchy" and drift.vertical_fraction < drift.horizontal_fraction
    with pytest.raises(ConfigError, match="robust_kernel"):
        from_dict(BackendConfig, {"robust_kernel": "tukey"})
    with pytest.raises(ConfigError, match="horizontal_fraction"):
        from_dict(DriftConfig, {"horizontal_fraction": -0.1})


def test_loop_closures_cut_ate_by_90_percent(sim, square_default):
    _, T_true, T_dr, idx = sim
    pg = square_default
    ate_dr, ate_opt = ate(T_dr[idx], T_true[idx]), ate(as_array(pg.optimized_poses()), T_true[idx])
    print(f"ATE DR {ate_dr:.3f} m -> optimised {ate_opt:.3f} m")
    assert ate_dr > 3.0  # the drift is real
    assert ate_opt <= 0.1 * ate_dr
    stats = {k: v for k, v in pg.stats.items() if k not in ("dr_bias", "dr_scale")}  # their own tests
    assert stats == {"submaps": len(idx), "closures_accepted": len(idx) - PER_LAP,
                     "closures_rejected": {}, "update_failures": 0}
    assert pg.stats["dr_scale"]["rebuilds"] == 0  # exact closures of a drifting DR: the model stays
    # map == odom at the first submap; T_map_odom is the latest correction
    np.testing.assert_allclose(pg.optimized_poses()[0], T_dr[0], atol=1e-5)
    k = len(idx) - 1
    np.testing.assert_allclose(pg.T_map_odom(), pg.optimized_poses()[k] @ geo.inv(T_dr[idx[k]]), atol=1e-9)


def test_isam2_matches_batch_lm(square_default):
    P, B = square_default.optimized_poses(), square_default.batch_optimize()
    errs = np.array([geo.pose_error(P[k], B[k]) for k in P])
    assert errs[:, 0].max() < 0.01 and errs[:, 1].max() < 0.01


def test_isam2_matches_batch_lm_without_kernel(sim):
    pg = run_square(sim, BackendConfig(robust_kernel="none"))
    P, B = pg.optimized_poses(), pg.batch_optimize()
    errs = np.array([geo.pose_error(P[k], B[k]) for k in P])
    assert errs[:, 0].max() < 0.01 and errs[:, 1].max() < 0.01


def _max_shift(a: dict, b: dict) -> float:
    return max(float(np.linalg.norm(a[k][:3, 3] - b[k][:3, 3])) for k in a)


def test_wrong_closure_robust_vs_plain(sim, square_default):
    """The kernel alone (closure selection off: since PCM + the gate, the defaults never let this closure in)."""
    wrong = (80, 60)  # 20 m off, between unrelated submaps of laps 2 and 1
    off = dict(pcm=False, gate=False, dr_bias=False)  # the DR bias gives a wrong closure a lever on the whole mission
    robust_cfg, plain_cfg = BackendConfig(**off), BackendConfig(robust_kernel="none", **off)
    robust = _max_shift(run_square(sim, robust_cfg, wrong=wrong).optimized_poses(),
                        run_square(sim, robust_cfg).optimized_poses())
    plain = _max_shift(run_square(sim, plain_cfg, wrong=wrong).optimized_poses(),
                       run_square(sim, plain_cfg).optimized_poses())
    print(f"wrong-closure max shift: cauchy {robust:.3f} m, none {plain:.3f} m")
    assert robust < 0.5
    assert plain > 3.0
    # the defaults: its DR link is long (500 m), so no short cycle exposes it to PCM; the gate against the estimate
    # (the correct closures already constrain 60 <-> 80 to centimetres) holds it out, the map does not move at all
    pg = run_square(sim, wrong=wrong)
    assert pg.closure_status()[wrong] == "inconsistent_with_graph"
    assert pg.stats["closures_rejected"] == {"inconsistent_with_graph": 1}
    assert _max_shift(pg.optimized_poses(), square_default.optimized_poses()) < 1e-6


def test_covariance_permutation_helpers():
    cov = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    cov[0, 3] = cov[3, 0] = 0.5  # x-rx correlation
    g = to_gtsam_cov(cov)
    np.testing.assert_array_equal(np.diag(g), [4.0, 5.0, 6.0, 1.0, 2.0, 3.0])
    assert g[3, 0] == 0.5
    np.testing.assert_array_equal(from_gtsam_cov(g), cov)


def test_closure_with_tight_x_loose_y_corrects_only_x():
    pg = PoseGraph(BackendConfig(robust_kernel="none"))
    pg.add_submap(0, 0, np.eye(4))
    pg.add_submap(1, 10 * NS, geo.make_T(t=[10.0, 0.0, 0.0]))  # DR sigma xy = 1 m
    cov = np.diag([1e-3, 1e3, 1e-2, 1e-3, 1e-3, 1e-3]) ** 2
    assert pg.add_loop_closure(closure(1, 0, geo.make_T(t=[10.5, 0.5, 0.0]), cov))
    t = pg.optimized_poses()[1][:3, 3]
    assert abs(t[0] - 10.5) < 0.01  # x pulled to the closure
    assert abs(t[1]) < 0.01  # y keeps DR
    m = pg.marginal_covariance(1)
    assert m[0, 0] < 0.011 ** 2 and m[1, 1] > 0.19 ** 2  # x from the closure (floored at 1 cm), y from DR


def test_marginal_covariance_order_and_growth():
    pg, walk = PoseGraph(WALK), PoseGraph(BackendConfig(dr_bias=False))
    for k in range(5):
        for g in (pg, walk):
            g.add_submap(k, k * NS, geo.make_T(t=[25.0 * k, 0.0, 0.0]), travelled_m=25.0 * k)
    m0, m4 = walk.marginal_covariance(0), walk.marginal_covariance(4)
    assert m4.shape == (6, 6) and np.allclose(m4, m4.T)
    assert np.all(np.linalg.eigvalsh(m4) > 0)
    assert np.trace(m4) > np.trace(m0)
    assert m4[2, 2] < m4[0, 0] and m4[3, 3] < m4[5, 5]  # z < x and roll < yaw: x y z rx ry rz order
    # along-track: the drift model's random walk over 100 m (1 % at 1 km: 10 m * sqrt(0.1))
    np.testing.assert_allclose(np.sqrt(m4[0, 0]), 0.01 * np.sqrt(100.0 * 1000.0), rtol=0.02)
    assert m4[1, 1] > m4[0, 0]  # cross-track also gets the yaw drift
    # with the DR bias (defaults: scale 1 %, course 1 deg, drift 0.02 m/s) over 100 m and 4 s, first order
    b = pg.marginal_covariance(4)
    c = WALK
    np.testing.assert_allclose(b[0, 0], m4[0, 0] + (c.dr_bias_scale_sigma * 100.0) ** 2
                               + (c.dr_bias_drift_sigma_mps * 4.0) ** 2, rtol=1e-3)
    np.testing.assert_allclose(b[1, 1], m4[1, 1] + (np.radians(c.dr_bias_course_sigma_deg) * 100.0) ** 2
                               + (c.dr_bias_drift_sigma_mps * 4.0) ** 2, rtol=1e-3)
    np.testing.assert_allclose(b[3:, 3:], m4[3:, 3:], rtol=1e-6, atol=1e-15)  # the bias does not touch the rotations


def test_submap_input_validation():
    pg = PoseGraph()
    pg.add_submap(3, 100, np.eye(4), travelled_m=0.0)
    bad = [
        dict(submap_id=3, stamp_ns=200, T_odom_submap=np.eye(4)),  # duplicate id
        dict(submap_id=2, stamp_ns=200, T_odom_submap=np.eye(4)),  # out-of-order id
        dict(submap_id=4, stamp_ns=100, T_odom_submap=np.eye(4)),  # stamp not increasing
        dict(submap_id=4, stamp_ns=200, T_odom_submap=np.eye(3)),  # shape
        dict(submap_id=4, stamp_ns=200, T_odom_submap=np.full((4, 4), np.nan)),  # non-finite
        dict(submap_id=4, stamp_ns=200, T_odom_submap=np.diag([2.0, 1.0, 1.0, 1.0])),  # non-rigid
        dict(submap_id=4, stamp_ns=200, T_odom_submap=np.eye(4), travelled_m=-1.0),  # travelled decreases
        dict(submap_id=4, stamp_ns=2.5, T_odom_submap=np.eye(4)),  # float stamp
        dict(submap_id=-1, stamp_ns=200, T_odom_submap=np.eye(4)),
    ]
    for kw in bad:
        with pytest.raises(ValueError):
            pg.add_submap(**kw)
    pg.add_submap(4, 200, geo.make_T(t=[1.0, 0.0, 0.0]), travelled_m=1.0)
    assert pg.stats["submaps"] == 2
    with pytest.raises(ValueError, match="unknown submap"):
        pg.marginal_covariance(99)


def test_degenerate_closures_rejected_graph_stays_usable(caplog):
    pg = PoseGraph(BackendConfig(robust_kernel="none", dr_residual_fraction=1.0))  # the known answer's DR
    for k in range(4):
        pg.add_submap(k, k * NS, geo.make_T(t=[10.0 * k, 0.0, 0.0]))
    before = pg.optimized_poses()
    T_nan = np.eye(4)
    T_nan[0, 3] = np.nan
    cov_nan = CLOSURE_COV.copy()
    cov_nan[2, 2] = np.nan
    asym = CLOSURE_COV.copy()
    asym[0, 1] = 0.01
    indefinite = CLOSURE_COV.copy()
    indefinite[0, 0] = -0.01
    cases = {
        "unknown_submap": closure(7, 0, np.eye(4)),
        "self_loop": closure(2, 2, np.eye(4)),
        "bad_pose": closure(3, 0, T_nan),
        "bad_covariance": closure(3, 0, np.eye(4), np.zeros((6, 6))),
    }
    with caplog.at_level(logging.WARNING, logger="bathy_lc_ros.backend"):
        for reason, lc in cases.items():
            assert not pg.add_loop_closure(lc), reason
        for cov in (cov_nan, asym, indefinite, np.eye(3)):
            assert not pg.add_loop_closure(closure(3, 0, geo.make_T(t=[30.0, 0, 0]), cov))
    assert "rejected" in caplog.text
    for k, T in pg.optimized_poses().items():
        np.testing.assert_allclose(T, before[k], atol=1e-9)
    # still usable: a good closure, then its duplicate (first kept), then more submaps
    assert pg.add_loop_closure(closure(3, 0, geo.make_T(t=[29.0, 0.0, 0.0])))
    assert not pg.add_loop_closure(closure(3, 0, geo.make_T(t=[35.0, 0.0, 0.0])))
    pg.add_submap(4, 4 * NS, geo.make_T(t=[40.0, 0.0, 0.0]))
    # DR var of three 10 m segments (drift model) vs closure 0.1^2: x3 = 30 - v_dr / (v_dr + 0.01)
    from bathy_lc_ros.verification.drift import DriftModel
    v_dr = 3 * DriftModel().segment_covariance(10.0)[0, 0]
    assert abs(pg.optimized_poses()[3][0, 3] - (30.0 - v_dr / (v_dr + 0.01))) < 1e-3
    st = pg.stats
    assert st["closures_accepted"] == 1 and st["submaps"] == 5
    assert st["closures_rejected"] == {"unknown_submap": 1, "self_loop": 1, "bad_pose": 1,
                                       "bad_covariance": 5, "duplicate": 1}
    with pytest.raises(ValueError):
        pg.add_loop_closure("not a closure")


class _FailingISAM:
    """Delegates to a real ISAM2 but raises like gtsam's IndeterminantLinearSystemException on update."""

    def __init__(self, isam):
        self._isam = isam

    def update(self, *args, **kwargs):
        raise RuntimeError("Indeterminant linear system detected while working near variable x3")

    def __getattr__(self, name):
        return getattr(self._isam, name)


def test_isam_failure_drops_factor_and_rebuilds(caplog):
    def build():
        pg = PoseGraph(WALK)  # DR loose enough for a closure 5 m off to reach iSAM2
        for k in range(4):
            pg.add_submap(k, k * NS, geo.make_T(t=[10.0 * k, 0.0, 0.0]))
        return pg

    pg, ref = build(), build()
    pg._isam = _FailingISAM(pg._isam)
    with caplog.at_level(logging.ERROR, logger="bathy_lc_ros.backend"):
        assert not pg.add_loop_closure(closure(3, 0, geo.make_T(t=[25.0, 0.0, 0.0])))
    assert "iSAM2 update failed" in caplog.text
    assert pg.stats["update_failures"] == 1 and pg.stats["closures_rejected"] == {"update_failed": 1}
    # rebuilt without the bad factor: same pair can be added again, results match a clean graph
    for g in (pg, ref):
        assert g.add_loop_closure(closure(3, 0, geo.make_T(t=[29.0, 0.0, 0.0])))
        g.add_submap(4, 4 * NS, geo.make_T(t=[40.0, 0.0, 0.0]))
    for k, T in ref.optimized_poses().items():
        np.testing.assert_allclose(pg.optimized_poses()[k], T, atol=1e-6)


def test_corrected_trajectory_interpolation_known_answer():
    # closure selection off: the second closure (0.2 rad from DR, while the first one pins submap 1) is meant to
    # contradict DR and the first closure, a known answer for the interpolation; PCM and the gate would (rightly)
    # hold it out
    # and the random-walk DR model alone (a bias would carry the first correction on to submap 2)
    cfg = BackendConfig(robust_kernel="none", min_closure_sigma_trans_m=1e-6, min_closure_sigma_rot_deg=1e-6,
                        pcm=False, gate=False, dr_bias=False)
    pg = PoseGraph(cfg)
    pg.add_submap(0, 0, np.eye(4))
    pg.add_submap(1, 10 * NS, geo.make_T(t=[10.0, 0.0, 0.0]))
    tight = np.eye(6) * 1e-10
    assert pg.add_loop_closure(closure(1, 0, geo.make_T(t=[10.0, 2.0, 0.0]), tight))  # true pose (10, 2, 0)
    np.testing.assert_allclose(pg.T_map_odom(), geo.make_T(t=[0.0, 2.0, 0.0]), atol=1e-4)
    # a new submap's initial estimate goes through the current correction
    pg.add_submap(2, 20 * NS, geo.make_T(geo.rot_z(0.3), [20.0, 0.0, 0.0]))
    np.testing.assert_allclose(pg.optimized_poses()[2][:3, 3], [20.0, 2.0, 0.0], atol=1e-3)
    T_odom_base = geo.make_T(geo.rot_z(0.1), [5.0, 1.0, -3.0])
    traj = Trajectory(np.array([-5, 5, 10, 15, 30], dtype=np.int64) * NS, np.array([T_odom_base] * 5))
    out = pg.corrected_trajectory(traj)
    np.testing.assert_array_equal(out.stamps_ns, traj.stamps_ns)
    np.testing.assert_allclose(out.poses[0], T_odom_base, atol=1e-4)  # before the first: identity correction
    np.testing.assert_allclose(out.poses[1][:3, 3], [5.0, 2.0, -3.0], atol=1e-4)  # half of (0, 2, 0)
    np.testing.assert_allclose(out.poses[2][:3, 3], [5.0, 3.0, -3.0], atol=1e-4)  # at submap 1
    np.testing.assert_allclose(out.poses[1][:3, :3], T_odom_base[:3, :3], atol=1e-4)
    # with rotation in the corrections: same as geometry.interpolate_T on them
    assert pg.add_loop_closure(closure(2, 0, geo.make_T(geo.rot_z(0.5), [20.0, 5.0, 0.0]), tight))
    P = pg.optimized_poses()
    C1 = P[1] @ geo.inv(geo.make_T(t=[10.0, 0.0, 0.0]))
    C2 = P[2] @ geo.inv(geo.make_T(geo.rot_z(0.3), [20.0, 0.0, 0.0]))
    out = pg.corrected_trajectory(traj)
    np.testing.assert_allclose(out.poses[3], geo.interpolate_T(C1, C2, 0.5) @ T_odom_base, atol=1e-9)
    np.testing.assert_allclose(out.poses[4], C2 @ T_odom_base, atol=1e-9)  # after the last: nearest
    np.testing.assert_allclose(P[2][:3, 3], [20.0, 5.0, 0.0], atol=1e-3)
    with pytest.raises(ValueError):
        pg.corrected_trajectory(Trajectory(np.array([0]), np.eye(4)[None].repeat(2, 0)))


def test_empty_graph():
    pg = PoseGraph()
    assert pg.optimized_poses() == {} and pg.batch_optimize() == {}
    np.testing.assert_array_equal(pg.T_map_odom(), np.eye(4))
    traj = Trajectory(np.array([0, 1]), np.array([np.eye(4)] * 2))
    np.testing.assert_array_equal(pg.corrected_trajectory(traj).poses, traj.poses)
    assert not pg.add_loop_closure(closure(1, 0, np.eye(4)))


@pytest.mark.parametrize("kernel", ["cauchy", "huber", "none"])
def test_each_kernel_small_graph_matches_batch(kernel):
    pg = PoseGraph(BackendConfig(robust_kernel=kernel))
    for k in range(4):
        pg.add_submap(k, k * NS, geo.make_T(geo.rot_z(0.1 * k), [10.0 * k, 0.0, 0.0]))
    assert pg.add_loop_closure(closure(3, 0, geo.make_T(geo.rot_z(0.29), [29.95, 0.05, 0.0])))
    P, B = pg.optimized_poses(), pg.batch_optimize()
    for k in P:
        t_err, r_err = geo.pose_error(P[k], B[k])
        assert t_err < 0.01 and r_err < 0.01
    assert abs(P[3][0, 3] - 30.0) > 1e-3  # the closure acted


def _replay_paper_graph(cfg: BackendConfig, drift=None) -> tuple[PoseGraph, np.ndarray]:
    """Every add_submap / add_loop_closure call of `process` on the simulated `paper` mission (seed 1), in order
    (recorded from the pipeline: 914 submaps, 52 closures, all within 2 m / 2 deg of the truth)."""
    from pathlib import Path
    d = np.load(Path(__file__).parent / "data" / "paper_seed1_graph.npz")
    g, ok, k = PoseGraph(cfg, drift), [], 0
    for n in range(len(d["ids"]) + 1):
        while k < len(d["lc_after"]) and d["lc_after"][k] == n:
            (src, tgt), (s_st, t_st) = d["lc_ids"][k], d["lc_stamps"][k]
            ok.append(g.add_loop_closure(LoopClosure(int(src), int(tgt), int(s_st), int(t_st), d["lc_T"][k],
                                                     d["lc_cov"][k], int(d["lc_matches"][k]), *d["lc_rms"][k])))
            k += 1
        if n < len(d["ids"]):
            g.add_submap(int(d["ids"][n]), int(d["stamps"][n]), d["T_odom_submap"][n], float(d["travelled_m"][n]))
    return g, np.array(ok)


def test_paper_scale_graph_keeps_every_closure_with_qr(caplog):
    """Regression: with Cholesky, iSAM2 hit 'indeterminant linear system' from submap 829 on and dropped 29 of
    52 correct closures; QR (the default) keeps all 52 and agrees with batch LM. Both with the back-end of the time
    (no DR bias; its custom factors make this replay 9x slower, and they are tested against batch LM on small
    graphs) and its DR noise (sigma = 2 % x segment length at 50 m spacing, as a random walk at 1 km)."""
    from bathy_lc_ros.config.drift import DriftConfig
    then = DriftConfig(horizontal_fraction=0.02 * 50 / np.sqrt(50 * 1000), vertical_fraction=0.002 * 50 / np.sqrt(
        50 * 1000), yaw_deg=0.02 * 50 * np.sqrt(1000 / 50), roll_pitch_deg=0.002 * 50 * np.sqrt(1000 / 50))
    with caplog.at_level(logging.ERROR, logger="bathy_lc_ros.backend"):
        g, ok = _replay_paper_graph(BackendConfig(dr_bias=False), then)
    assert BackendConfig().factorization == "QR"
    assert ok.all() and len(ok) == 52 and g.stats["update_failures"] == 0
    assert _max_shift(g.optimized_poses(), g.batch_optimize()) < 0.05
    chol, ok_chol = _replay_paper_graph(BackendConfig(factorization="CHOLESKY", dr_bias=False), then)
    assert chol.stats["update_failures"] > 0 and not ok_chol.all()  # the failure this guards against
