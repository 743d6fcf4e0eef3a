"""The DR bias in the pose graph (backend/dr_bias.py): exact Jacobians against finite differences, the closed-form
relative covariance against the graph's marginals, and a lawn-mower survey whose DR has a known scale factor,
course bias and drift: closures at the crossings recover them and correct the whole mission."""
from __future__ import annotations

import math

import gtsam
import pytest
import numpy as np

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.backend import PoseGraph
from bathy_lc_ros.backend.dr_bias import (bias_key, bias_relative_covariance, bias_sigmas, corrected_increment,
                                          bias_prior, distortion_bias_factor, dr_bias_factor, increment_error)
from bathy_lc_ros.config.backend import BackendConfig
from bathy_lc_ros.products.report import _bias_text
from bathy_lc_ros.types import LoopClosure

NS = 1_000_000_000


def test_factor_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)

    def pose():
        return geo.make_T(gtsam.Rot3.RzRyRx(*rng.normal(0.0, [0.02, 0.02, 1.0])).matrix(), rng.normal(0.0, 50.0, 3))

    T_i, T_j = pose(), pose()
    Z = geo.inv(T_i) @ T_j @ geo.make_T(geo.rot_z(0.01), [0.3, -0.2, 0.1])
    bias = np.array([0.01, 0.02, 0.03, -0.02])
    ki, kj, kb = gtsam.symbol("x", 1), gtsam.symbol("x", 2), bias_key(0)
    f = dr_bias_factor(ki, kj, kb, Z, 0.7, 120.0, gtsam.noiseModel.Unit.Create(6))
    v = gtsam.Values()
    v.insert(ki, gtsam.Pose3(T_i))
    v.insert(kj, gtsam.Pose3(T_j))
    v.insert(kb, bias)
    A, _ = f.linearize(v).jacobian()
    e0 = f.unwhitenedError(v)
    # the reference twin: the same error from the corrected increment, plain gtsam
    np.testing.assert_allclose(e0, increment_error(corrected_increment(Z, 0.7, 120.0, bias)[0], T_i, T_j))
    cols, eps = [], 1e-6
    for k, dim in ((ki, 6), (kj, 6), (kb, 4)):
        for a in range(dim):
            w = gtsam.Values(v)
            d = np.zeros(dim)
            d[a] = eps
            w.update(k, v.atPose3(k).retract(d) if dim == 6 else v.atVector(k) + d)
            cols.append((f.unwhitenedError(w) - e0) / eps)
    np.testing.assert_allclose(A, np.array(cols).T, atol=2e-4 * np.abs(A).max())


def test_corrected_increment_inverts_the_dr_error_model():
    # the true displacement d over dt, heading psi: DR measures (1 + s) Rz(b) d + c dt (world), in its own frame
    s, b, c, psi, dt = 0.004, math.radians(0.7), np.array([0.01, -0.005]), 0.6, 300.0
    d_true = np.array([400.0, 250.0])
    cb, sb = math.cos(b), math.sin(b)
    d_dr = (1 + s) * np.array([cb * d_true[0] - sb * d_true[1], sb * d_true[0] + cb * d_true[1]]) + c * dt
    R = geo.rot_z(psi)
    Z = geo.make_T(np.eye(3), R.T @ np.r_[d_dr, 0.0])
    Zc, _ = corrected_increment(Z, psi, dt, [s, b, *c])
    np.testing.assert_allclose(R @ Zc[:3, 3], np.r_[d_true, 0.0], atol=1e-9)


def _lawnmower(scale, course_deg, drift, speed=2.0, step=50.0):
    """4 lines of 1 km along y (100 m apart), then one line back along x across all of them; submaps every 50 m.
    DR: the true increments with the bias applied (no noise)."""
    pts = [np.array([100.0 * i, y]) for i in range(4) for y in (np.arange(0, 1001, step) if i % 2 == 0
                                                                 else np.arange(1000, -1, -step))]
    pts += [np.array([x, 500.0]) for x in np.arange(300.0, -1, -step)]
    P = np.array(pts)
    heading = np.r_[np.arctan2(*np.diff(P, axis=0).T[::-1]), 0.0]
    heading[-1] = heading[-2]
    seg = np.r_[0.0, np.linalg.norm(np.diff(P, axis=0), axis=1)]
    t = np.cumsum(seg) / speed
    b = math.radians(course_deg)
    Rb = np.array([[math.cos(b), -math.sin(b)], [math.sin(b), math.cos(b)]])
    D = np.vstack([P[0], P[0] + np.cumsum([(1 + scale) * Rb @ (P[k] - P[k - 1]) + np.asarray(drift) * (t[k] - t[k - 1])
                                           for k in range(1, len(P))], axis=0)])
    gt = [geo.make_T(geo.rot_z(h), [*p, -50.0]) for h, p in zip(heading, P)]
    dr = [geo.make_T(geo.rot_z(h), [*p, -50.0]) for h, p in zip(heading, D)]
    return gt, dr, t, np.cumsum(seg)


def _fly_with_crossings(pg, gt, dr, t, travel, distortion=None, sigmas=None) -> list:
    """Add the lawnmower's submaps to ``pg`` and, from the last line, closures onto the line submaps within 30 m
    (true relative poses); ``distortion(k, j)``: each closure's (shear, stretch) or None, with covariance
    diag(``sigmas``^2). The closures' (source, target) pairs."""
    cov = np.diag([0.05 ** 2] * 3 + [math.radians(0.05) ** 2] * 3)
    pairs = []
    for k in range(len(gt)):
        pg.add_submap(k, int(t[k] * NS), dr[k], travelled_m=float(travel[k]))
        if k < len(gt) - 7:
            continue
        for j in range(len(gt) - 7):
            if np.linalg.norm(gt[j][:2, 3] - gt[k][:2, 3]) < 30.0:
                d = None if distortion is None else distortion(k, j)
                pg.add_loop_closure(LoopClosure(k, j, int(t[k] * NS), int(t[j] * NS), geo.inv(gt[j]) @ gt[k], cov,
                                                100, 0.0, 0.0, distortion=d,
                                                distortion_covariance=None if d is None else np.diag(sigmas ** 2)))
                pairs.append((k, j))
    return pairs


def _ate(pg, gt) -> float:
    P = pg.optimized_poses()
    return float(np.sqrt(np.mean([np.linalg.norm(P[k][:2, 3] - gt[k][:2, 3]) ** 2 for k in range(len(gt))])))


def _run(cfg, gt, dr, t, travel):
    pg = PoseGraph(cfg)
    _fly_with_crossings(pg, gt, dr, t, travel)
    return _ate(pg, gt), pg


def test_bias_from_crossing_closures_corrects_the_whole_mission():
    """A constant DR drift (10, -7) mm/s over the 38 min mission: 4 closures where the last line crosses the others
    estimate it, and the correction reaches every submap (the random-walk graph only bends the chain between the
    closures' ends). A scale factor or course bias alone is a similarity about the start, which closures at one
    place cannot see: not asserted here."""
    gt, dr, t, travel = _lawnmower(scale=0.0, course_deg=0.0, drift=(0.010, -0.007))
    ate_dr = float(np.sqrt(np.mean([np.linalg.norm(a[:2, 3] - b[:2, 3]) ** 2 for a, b in zip(dr, gt)])))
    ate_walk, _ = _run(BackendConfig(dr_bias=False), gt, dr, t, travel)
    ate_bias, pg = _run(BackendConfig(), gt, dr, t, travel)
    print(f"ATE DR {ate_dr:.2f} m, random-walk graph {ate_walk:.2f} m, with the DR bias {ate_bias:.2f} m")
    assert pg.stats["closures_accepted"] == 4
    assert ate_dr > 10.0 and ate_walk > 0.1 * ate_dr
    assert ate_bias < 0.1 * ate_dr and ate_bias < 0.6 * ate_walk
    # MAP under both priors: the random walk (1 % of distance) takes part of the discrepancy, the bias the rest
    est = pg.dr_bias()
    drift = np.asarray(est.drift_mps)
    assert np.dot(drift, [0.010, -0.007]) / np.linalg.norm(drift) / np.hypot(0.010, 0.007) > 0.99  # direction
    assert 0.3 < np.linalg.norm(drift) / np.hypot(0.010, 0.007) < 1.1
    assert abs(est.scale) < 1e-3 and abs(math.degrees(est.course_rad)) < 0.05
    assert PoseGraph(BackendConfig(dr_bias=False)).dr_bias() is None


def test_bias_factors_get_isam2s_values_without_a_copy():
    """pybind copies a C++ Values into each Python CustomFactor call unless a Python object already wraps it: the
    graph holds iSAM2's linearisation point so every DR-bias factor sees that one object (a copy per call made
    the paper mission's back-end O(submaps^2): 158 s -> 73 s)."""
    pg = PoseGraph(BackendConfig())
    for i in range(3):
        pg.add_submap(i, (i + 1) * NS, geo.make_T(np.eye(3), [50.0 * i, 0.0, 0.0]))
    seen = []

    def error(this, values, H):
        seen.append(values)
        if H is not None:
            H[0] = np.eye(4)
        return values.atVector(bias_key(0))

    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(4), [bias_key(0)], error))
    pg._isam.update(g, gtsam.Values())
    assert seen and all(v is pg._theta for v in seen)
    pg._rebuild()  # a rebuilt iSAM2 is held too
    seen.clear()
    pg._isam.update(g, gtsam.Values())
    assert seen and all(v is pg._theta for v in seen)


def test_bias_relative_covariance_matches_the_graph_marginals():
    cfg = BackendConfig(dr_residual_fraction=1.0)  # the random walk as the walk-only graph's
    pg = PoseGraph(cfg)
    T = [geo.make_T(geo.rot_z(0.4), [0.0, 0.0, 0.0]), geo.make_T(geo.rot_z(0.4), [300.0, 200.0, 0.0])]
    for k in range(2):
        pg.add_submap(k, k * 100 * NS, T[k], travelled_m=360.6 * k)
    walk = PoseGraph(BackendConfig(dr_bias=False))
    for k in range(2):
        walk.add_submap(k, k * 100 * NS, T[k], travelled_m=360.6 * k)
    C = bias_relative_covariance(T[0], T[1], 100.0, bias_sigmas(cfg.dr_bias_scale_sigma, cfg.dr_bias_course_sigma_deg,
                                                               cfg.dr_bias_drift_sigma_mps))
    # submap 0 is held by a tight prior: the marginal of 1 is its relative pose's covariance
    np.testing.assert_allclose(pg.marginal_covariance(1)[:3, :3], walk.marginal_covariance(1)[:3, :3] + C[:3, :3],
                               rtol=1e-3, atol=1e-6)


def test_markov_transition_is_stationary_and_its_jacobians_exact():
    """b_j = a b_i + w: the twin error, Jacobians by finite differences, and a chain of blocks under the prior
    alone keeps every block's marginal at the prior sigma (stationary), with correlation a^k between blocks k apart."""
    from bathy_lc_ros.backend.dr_bias import bias_prior, bias_transition_factor, markov_coefficient

    sig, a = bias_sigmas(0.01, 1.0, 0.01), markov_coefficient(300.0, 1200.0)
    assert a == pytest.approx(math.exp(-0.25))
    f = bias_transition_factor(bias_key(0, 0), bias_key(0, 1), a, sig)
    v = gtsam.Values()
    b0, b1 = np.array([0.003, 0.01, 0.002, -0.004]), np.array([0.001, -0.02, 0.0, 0.005])
    v.insert(bias_key(0, 0), b0)
    v.insert(bias_key(0, 1), b1)
    np.testing.assert_allclose(f.unwhitenedError(v), b1 - a * b0)
    A, _ = f.linearize(v).jacobian()
    np.testing.assert_allclose(A, np.hstack([-a * np.eye(4), np.eye(4)]) / (sig * math.sqrt(1 - a * a))[:, None])
    g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(bias_prior(bias_key(0, 0), sig))
    vals.insert(bias_key(0, 0), np.zeros(4))
    for k in range(1, 6):
        g.add(bias_transition_factor(bias_key(0, k - 1), bias_key(0, k), a, sig))
        vals.insert(bias_key(0, k), np.zeros(4))
    m = gtsam.Marginals(g, vals)
    for k in range(6):
        np.testing.assert_allclose(np.sqrt(np.diag(m.marginalCovariance(bias_key(0, k)))), sig, rtol=1e-9)
    C = m.jointMarginalCovariance([bias_key(0, 0), bias_key(0, 3)]).fullMatrix()
    np.testing.assert_allclose(np.diag(C[:4, 4:]) / sig ** 2, a ** 3, rtol=1e-9)
    with pytest.raises(ValueError, match="Gauss-Markov"):
        bias_transition_factor(bias_key(0, 0), bias_key(0, 1), 1.0, sig)
    from bathy_lc_ros.config.base import ConfigError, from_dict
    with pytest.raises(ConfigError, match="dr_bias_correlation_s"):
        from_dict(BackendConfig, {"dr_bias_correlation_s": 10.0})


def test_markov_bias_keeps_clustered_closure_errors_local():
    """DR without any bias, and the closures of the last line onto the third and fourth lines all 2.5 m off the same
    way (a consistent error of a noisy sonar): a constant bias turns them into a mission-wide scale / course / drift and moves the first lines,
    which no closure touches; the Gauss-Markov bias (tau 10 min of a 38 min mission) leaves them near DR. With a
    true constant drift it still corrects the part the closures observe."""
    gt, dr, t, travel = _lawnmower(scale=0.0, course_deg=0.0, drift=(0.0, 0.0))
    off = geo.make_T(np.eye(3), [2.0, -1.5, 0.0])
    first = range(0, 42)  # the first two lines (21 submaps each)

    def run(cfg, dr_poses, err_T):
        pg = PoseGraph(cfg)
        cov = np.diag([0.2 ** 2] * 3 + [math.radians(0.1) ** 2] * 3)
        for k in range(len(gt)):
            pg.add_submap(k, int(t[k] * NS), dr_poses[k], travelled_m=float(travel[k]))
            if k >= len(gt) - 7:
                for j in range(len(first), len(gt) - 7):  # onto lines 3 and 4 only
                    if np.linalg.norm(gt[j][:2, 3] - gt[k][:2, 3]) < 30.0:
                        pg.add_loop_closure(LoopClosure(k, j, int(t[k] * NS), int(t[j] * NS),
                                                        geo.inv(gt[j]) @ gt[k] @ err_T, cov, 100, 0.0, 0.0))
        P = pg.optimized_poses()
        e = np.array([np.linalg.norm(P[k][:2, 3] - gt[k][:2, 3]) for k in range(len(gt))])
        return float(np.sqrt(np.mean(e[list(first)] ** 2))), float(np.sqrt(np.mean(e ** 2))), pg

    const_first, const_all, pg = run(BackendConfig(), dr, off)
    gm_first, gm_all, pg_gm = run(BackendConfig(dr_bias_correlation_s=600.0), dr, off)
    print(f"first lines off by: constant bias {const_first:.2f} m, Gauss-Markov {gm_first:.2f} m; "
          f"all {const_all:.2f} / {gm_all:.2f} m")
    assert pg.stats["closures_accepted"] == pg_gm.stats["closures_accepted"] == 2
    assert const_first > 0.3 and gm_first < 0.2 * const_first
    assert gm_all < const_all
    # the estimate of the blocks at the closures moved; the first block stayed near its zero prior mean
    gm_last = np.abs(np.asarray(pg_gm.dr_bias().drift_mps)).max()
    assert gm_last > 1e-4
    assert np.abs(pg_gm.dr_bias(stamp_ns=0).drift_mps).max() < 0.3 * gm_last
    # a true constant drift, closures onto every line: the Gauss-Markov bias still corrects more than the random
    # walk alone (2.0 vs 2.9 m; the constant bias, the true model here, 1.4 m)
    gt2, dr2, t2, travel2 = _lawnmower(scale=0.0, course_deg=0.0, drift=(0.010, -0.007))
    ate_walk = _run(BackendConfig(dr_bias=False), gt2, dr2, t2, travel2)[0]
    ate_gm = _run(BackendConfig(dr_bias_correlation_s=600.0), gt2, dr2, t2, travel2)[0]
    assert ate_gm < 0.8 * ate_walk


def test_a_smaller_residual_random_walk_lets_the_bias_explain_the_drift():
    """The same constant drift as above with noise-free DR: with the DR factors' horizontal sigma cut to a tenth
    (``dr_residual_fraction``), the random walk no longer takes part of the discrepancy: the bias estimate reaches
    the true drift and the whole trajectory follows; the PCM / gate drift model is unchanged (both keep the 4)."""
    gt, dr, t, travel = _lawnmower(scale=0.0, course_deg=0.0, drift=(0.010, -0.007))
    ate_full, pg_full = _run(BackendConfig(dr_residual_fraction=1.0), gt, dr, t, travel)
    ate_tenth, pg = _run(BackendConfig(dr_residual_fraction=0.1), gt, dr, t, travel)
    assert BackendConfig().dr_residual_fraction == 0.1  # the default
    print(f"ATE with the drift model's random walk {ate_full:.2f} m, a tenth of it {ate_tenth:.2f} m")
    assert pg.stats["closures_accepted"] == pg_full.stats["closures_accepted"] == 4
    assert ate_tenth < 0.5 * ate_full
    full = np.linalg.norm(pg_full.dr_bias().drift_mps) / np.hypot(0.010, 0.007)
    tenth = np.linalg.norm(pg.dr_bias().drift_mps) / np.hypot(0.010, 0.007)
    assert abs(tenth - 1.0) < 0.1 and abs(tenth - 1.0) < 0.5 * abs(full - 1.0)


def test_closures_distortion_measures_the_similarity_that_relative_poses_cannot_see():
    """A constant course bias (0.4 deg) and DVL scale error (0.4 %) alone turn and stretch the whole DR trajectory
    about its start: every revisit stays consistent, so closures at their true relative poses change nothing. The
    submaps' along-track distortion measures both (verification/refine.py); carried by the closures
    (``distortion``, each 0.3 deg / 0.3 % off at random) the bias is found and the whole mission corrected. The
    measurement stands and falls with its closure."""
    gt, dr, t, travel = _lawnmower(scale=0.004, course_deg=0.4, drift=(0.0, 0.0))
    ate_dr = float(np.sqrt(np.mean([np.linalg.norm(a[:2, 3] - b[:2, 3]) ** 2 for a, b in zip(dr, gt)])))
    rng = np.random.default_rng(3)
    sig = np.array([math.radians(0.3), 0.003])

    def run(cfg, with_distortion):
        def measured(k, j):  # drawn for every closure, attached or not
            d = np.array([math.radians(0.4), 0.004]) + rng.normal(0.0, sig)
            return d if with_distortion else None

        pg = PoseGraph(cfg)
        pairs = _fly_with_crossings(pg, gt, dr, t, travel, measured, sig)
        return _ate(pg, gt), pg, pairs

    ate_plain, pg_plain, _ = run(BackendConfig(distortion_bias="course_scale", distortion_bias_min_closures=1), False)
    ate_off, _, _ = run(BackendConfig(distortion_bias="off", distortion_bias_min_closures=1), True)
    ate_dist, pg, pairs = run(BackendConfig(distortion_bias="course_scale", distortion_bias_min_closures=1), True)
    ate_course, pg_course, _ = run(BackendConfig(distortion_bias="course", distortion_bias_min_closures=1), True)
    est = pg.dr_bias()
    print(f"ATE DR {ate_dr:.2f} m; closures {ate_plain:.2f} m; with their distortion {ate_dist:.2f} m "
          f"(scale {est.scale * 100:.2f} %, course {math.degrees(est.course_rad):.2f} deg)")
    assert pg.stats["closures_accepted"] == pg_plain.stats["closures_accepted"] == 4
    assert ate_dr > 3.0 and ate_plain > 0.9 * ate_dr and ate_off == pytest.approx(ate_plain, abs=1e-6)
    assert ate_dr > ate_course > ate_dist and abs(pg_course.dr_bias().scale) < 1e-4  # the turn only
    assert ate_dist < 0.5 * ate_dr  # 4 measurements, each 0.3 deg / 0.3 %: their mean is ~0.15 deg / % off
    assert abs(est.scale - 0.004) < 0.002 and abs(math.degrees(est.course_rad) - 0.4) < 0.25
    for pair in pairs:  # the measurements leave with their closures: back to the zero prior
        pg.remove_loop_closure(*pair, "test")
    est = pg.dr_bias()
    assert abs(est.scale) < 1e-4 and abs(math.degrees(est.course_rad)) < 0.01


def test_closures_distortion_carries_the_drift_s_share_and_the_bias_is_still_found():
    """With a drift c the submaps' distortion is the bias's (b, s) plus a share of c that depends on both submaps'
    headings and speeds (dr_bias.distortion_drift_gain; its relief dependence: test_verification_registration).
    Closures whose distortion carries that share (at the true headings and the true 2 m/s, each 0.1 deg / 0.1 %
    off) give the course bias and the scale error; read as (b, s) alone they would be 0.3 deg / 0.3 % off."""
    from bathy_lc_ros.backend.dr_bias import distortion_drift_gain

    course, scale, drift = 0.4, 0.004, np.array([0.020, -0.020])
    gt, dr, t, travel = _lawnmower(scale=scale, course_deg=course, drift=tuple(drift))
    rng = np.random.default_rng(4)
    sig = np.array([math.radians(0.1), 0.001])
    shares = []
    yaw = [math.atan2(T[1, 0], T[0, 0]) for T in gt]

    def measured(k, j):  # the drift's share at the true headings and speed
        share = distortion_drift_gain(yaw[k], 2.0, yaw[j], 2.0) @ drift
        shares.append(share)
        return np.array([math.radians(course), scale]) + share + rng.normal(0.0, sig)

    pg = PoseGraph(BackendConfig(distortion_bias="course_scale", distortion_bias_min_closures=1))
    _fly_with_crossings(pg, gt, dr, t, travel, measured, sig)
    est = pg.dr_bias()
    mean_share = np.abs(np.mean(shares, axis=0))
    print(f"drift's share {np.degrees(mean_share[0]):.2f} deg / {mean_share[1] * 100:.2f} %; estimated course "
          f"{math.degrees(est.course_rad):.3f} deg, scale {est.scale * 100:.3f} %")
    assert pg.stats["closures_accepted"] == 4 and pg.stats["dr_bias"]["distortion_measurements"] == 4
    assert abs(pg.stats["dr_bias"]["distortion_error"]["shear_deg"]) < 0.1  # the measurements agree with the model
    text = _bias_text(pg.stats["dr_bias"])  # the row `process` prints
    assert f"course {math.degrees(est.course_rad):+.2f} deg" in text and "4 closures measure it" in text, text
    assert mean_share[0] > math.radians(0.2) and mean_share[1] > 0.002  # reading it as the bias would be wrong
    assert abs(math.degrees(est.course_rad) - course) < 0.1 and abs(est.scale - scale) < 0.001


def test_a_few_distortion_measurements_do_not_turn_the_whole_mission():
    """DR with no course bias; every closure's distortion reads a confident -1 deg shear (one place's heading
    excursion or relief bias). With fewer closures than ``distortion_bias_min_closures`` carrying one, none of them
    enters: the map is the relative poses' alone. At the threshold they all enter and turn the mission; when
    closures leave the graph again below it, so do all the measurements."""
    gt, dr, t, travel = _lawnmower(scale=0.0, course_deg=0.0, drift=(0.0, 0.0))
    sig = np.array([math.radians(0.3), 0.003])
    wrong = lambda k, j: np.array([math.radians(-1.0), 0.0])  # noqa: E731

    def run(n_min):
        pg = PoseGraph(BackendConfig(distortion_bias="course", distortion_bias_min_closures=n_min))
        return pg, _fly_with_crossings(pg, gt, dr, t, travel, wrong, sig)

    plain = PoseGraph(BackendConfig(distortion_bias="off"))
    _fly_with_crossings(plain, gt, dr, t, travel, wrong, sig)
    pg, pairs = run(len(_fly_with_crossings(PoseGraph(), gt, dr, t, travel)) + 1)
    assert pg.stats["closures_accepted"] == len(pairs) == 4
    assert pg.stats["dr_bias"]["distortion_measurements"] == 4 and not pg.stats["dr_bias"]["distortion_in_graph"]
    assert abs(math.degrees(pg.dr_bias().course_rad)) < 1e-3
    assert "4 closures carry a distortion measurement, kept out" in _bias_text(pg.stats["dr_bias"])
    assert _ate(pg, gt) == pytest.approx(_ate(plain, gt), abs=1e-3)
    pg4, pairs = run(4)
    assert pg4.stats["dr_bias"]["distortion_in_graph"] and math.degrees(pg4.dr_bias().course_rad) < -0.3
    assert _ate(pg4, gt) > _ate(plain, gt) + 0.5  # what the guard keeps out
    pg4.remove_loop_closure(*pairs[0], "test")  # 3 left: every measurement leaves with the 4th
    assert not pg4.stats["dr_bias"]["distortion_in_graph"]
    assert abs(math.degrees(pg4.dr_bias().course_rad)) < 1e-3


def test_a_shared_systematic_error_bounds_what_many_distortion_measurements_tell():
    """N measurements z_i = b + e + n_i of the course bias b (prior sigma_b) that share one error e (sigma_e) and
    have their own noise n_i: the graph's posterior is the closed-form Gaussian one, mean z * sb^2 / (sb^2 + se^2 +
    sn^2 / N); without e it is z * sb^2 / (sb^2 + sn^2 / N), and N measurements no longer pin b below sigma_e."""
    from bathy_lc_ros.backend.dr_bias import distortion_error_key, distortion_error_prior

    sb, se, sn, n, z = math.radians(0.5), math.radians(0.3), math.radians(0.2), 12, math.radians(0.8)
    sig = np.array([0.01, sb, 0.01, 0.01])
    for with_e in (False, True):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        g.add(bias_prior(bias_key(0), sig))
        v.insert(bias_key(0), np.zeros(4))
        key_e = None
        if with_e:
            key_e = distortion_error_key(0)
            g.add(distortion_error_prior(key_e, [se, 0.001]))
            v.insert(key_e, np.zeros(2))
        for _ in range(n):
            g.add(distortion_bias_factor(bias_key(0), np.array([z, 0.0]), gtsam.noiseModel.Isotropic.Sigma(1, sn),
                                         course_only=True, key_e=key_e))
        est = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
        var = sb ** 2 + (se ** 2 if with_e else 0.0) + sn ** 2 / n
        b = est.atVector(bias_key(0))[1]
        assert b == pytest.approx(z * sb ** 2 / var, rel=1e-6)
        sigma_b = math.sqrt(gtsam.Marginals(g, est).marginalCovariance(bias_key(0))[1, 1])
        assert sigma_b == pytest.approx(math.sqrt(sb ** 2 - sb ** 4 / var), rel=1e-6)
    assert sigma_b > 0.5 * se  # (without e: sn / sqrt(N)-ish, 0.06 deg)
