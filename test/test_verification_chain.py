"""The prior chained through a verified closure (verification/chain.py): its covariance against Monte Carlo of the
composed perturbations, its pose against the truth on a drifting track, the anchor it picks and when it has none."""
from __future__ import annotations

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.drift import DriftConfig
from bathy_lc_ros.verification.chain import ClosureChain, chain_pose
from bathy_lc_ros.verification.drift import DriftModel, DriftTrack, horizontal_sigma


def _perturb(T, C, rng, n):
    """(n, 4, 4) T exp(xi), xi ~ N(0, C) (translation and rotation parts exponentiated separately: first order
    alike; the rotation by Rodrigues, batched)."""
    xi = rng.multivariate_normal(np.zeros(6), C, size=n)
    w = xi[:, 3:]
    th = np.linalg.norm(w, axis=1)[:, None, None]
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K -= K.transpose(0, 2, 1)
    E = np.tile(np.eye(4), (n, 1, 1))
    E[:, :3, :3] += np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * (K @ K)
    E[:, :3, 3] = xi[:, :3]
    return T @ E


def test_chained_covariance_matches_monte_carlo_of_the_composed_perturbations():
    rng = np.random.default_rng(3)
    T_ta = geo.make_T(geo.rot_z(0.4), [60.0, -10.0, 0.5])
    T_ab = geo.make_T(geo.rot_z(2.9), [30.0, 45.0, -1.0])  # a crossing line: source near-opposite heading
    T_bs = geo.make_T(geo.rot_z(-0.1), [120.0, 3.0, 0.2])
    C_ta = np.diag([0.8, 0.5, 0.1, 1e-5, 1e-5, np.radians(0.3)]) ** 2
    C_ab = np.diag([0.6, 1.2, 0.2, 1e-4, 1e-4, np.radians(0.4)]) ** 2
    C_bs = np.diag([1.0, 0.7, 0.1, 1e-5, 1e-5, np.radians(0.5)]) ** 2
    T, C = chain_pose(T_ta, C_ta, T_ab, C_ab, T_bs, C_bs)
    assert np.allclose(T, T_ta @ T_ab @ T_bs)
    n = 20000
    S = _perturb(T_ta, C_ta, rng, n) @ _perturb(T_ab, C_ab, rng, n) @ _perturb(T_bs, C_bs, rng, n)
    D = np.array([geo.se3_delta(T, S_k) for S_k in S])
    C_mc = np.cov(D.T)
    sd = np.sqrt(np.diag(C))
    # the horizontal block and yaw within 5 % (sampling error ~1 %; first order: the yaw lever arm dominates)
    idx = [0, 1, 5]
    assert np.allclose(C_mc[np.ix_(idx, idx)] / np.outer(sd[idx], sd[idx]),
                       C[np.ix_(idx, idx)] / np.outer(sd[idx], sd[idx]), atol=0.05)
    assert np.allclose(np.sqrt(np.diag(C_mc))[idx], sd[idx], rtol=0.05)
    # the 120 m leg after the closure turns its yaw sigma into metres across: more than any term alone
    assert horizontal_sigma(C) > max(horizontal_sigma(C_ta), horizontal_sigma(C_ab), horizontal_sigma(C_bs))


def _track_with_drift(rng):
    """Two passes of a line (out along +x, back along -x 30 m aside), 60 m per submap; DR = truth with a heading
    error that grows along the track. → (track, true poses, DR poses, travel)."""
    true, travel = [], []
    for k in range(40):
        out = k < 20
        x = 60.0 * k if out else 60.0 * (39 - k)
        true.append(geo.make_T(geo.rot_z(0.0 if out else np.pi), [x, 0.0 if out else 30.0, -50.0]))
        travel.append(60.0 * k)
    dr = [true[0]]
    for k in range(1, 40):
        step = geo.inv(true[k - 1]) @ true[k]
        dr.append(dr[-1] @ geo.make_T(geo.rot_z(np.radians(0.4)), [0, 0, 0]) @ step)  # 0.4 deg per submap
    track = DriftTrack(DriftModel(DriftConfig(horizontal_fraction=0.02)))
    for k in range(40):
        track.add(k, dr[k], travel[k])
    return track, true, dr, travel


def test_the_chained_prior_is_the_truth_where_dr_drifted_and_far_tighter_than_dr():
    rng = np.random.default_rng(0)
    track, true, dr, travel = _track_with_drift(rng)
    chain = ClosureChain(track, max_leg_m=500.0)
    a, b = 10, 29  # a verified closure: source 29 of the return pass onto target 10 of the way out, exact
    chain.add(a, b, geo.inv(true[a]) @ true[b], np.diag([0.5, 0.5, 0.1, 1e-3, 1e-3, 1e-3]) ** 2, travel[a], travel[b])
    t, s = 8, 31  # a pair nearby: two submaps from the anchor on each pass
    cp = chain.prior(t, s, travel[t], travel[s])
    assert cp is not None and cp.anchor == (a, b)
    T_true = geo.inv(true[t]) @ true[s]
    T_dr = geo.inv(dr[t]) @ dr[s]
    err_chain = geo.pose_error(cp.T_target_source, T_true)[0]
    err_dr = geo.pose_error(T_dr, T_true)[0]
    assert err_dr > 20.0  # DR's heading error over the loop: tens of metres
    # the chain carries the heading error of the 4 submaps of its legs only (0.4 deg each, over < 200 m of lever)
    assert err_chain < 0.2 * err_dr
    sigma_dr = horizontal_sigma(track.relative_covariance(t, s))
    assert horizontal_sigma(cp.covariance) < 0.5 * sigma_dr


def test_the_tightest_anchor_is_picked_and_none_beyond_the_leg_limit():
    rng = np.random.default_rng(1)
    track, true, _dr, travel = _track_with_drift(rng)
    chain = ClosureChain(track, max_leg_m=300.0)
    C = np.diag([0.5, 0.5, 0.1, 1e-3, 1e-3, 1e-3]) ** 2
    assert chain.prior(8, 31, travel[8], travel[31]) is None  # no anchor yet
    for a, b in ((4, 35), (9, 30)):
        chain.add(a, b, geo.inv(true[a]) @ true[b], C, travel[a], travel[b])
    assert chain.prior(8, 31, travel[8], travel[31]).anchor == (9, 30)  # 1 submap away on each pass, not 4
    assert chain.prior(1, 38, travel[1], travel[38]).anchor == (4, 35)
    assert chain.prior(15, 24, travel[15], travel[24]) is None  # both anchors > 300 m of travel away
    with pytest.raises(ValueError, match="finite"):
        chain.add(1, 2, np.full((4, 4), np.nan), C, 0.0, 1.0)
    with pytest.raises(ValueError, match="max_leg_m"):
        ClosureChain(track, 0.0)


def _noisy_track(err_scale: float, seed: int):
    """The two passes of _track_with_drift with DR a random walk ``err_scale`` times the drift model's own
    (horizontal_fraction 0.02), drawn per 60 m segment. → (track, true poses, travel)."""
    rng = np.random.default_rng(seed)
    _, true, _, travel = _track_with_drift(rng)
    model = DriftModel(DriftConfig(horizontal_fraction=0.02))
    C_seg = model.segment_covariance(60.0) * err_scale ** 2
    dr = [true[0]]
    for k in range(1, 40):
        dr.append(dr[-1] @ (geo.inv(true[k - 1]) @ true[k]) @ _perturb(np.eye(4), C_seg, rng, 1)[0])
    track = DriftTrack(model)
    for k in range(40):
        track.add(k, dr[k], travel[k])
    return track, true, travel


C_CLOSURE = np.diag([0.3, 0.3, 0.05, 1e-3, 1e-3, 1e-3]) ** 2


def _anchored(err_scale: float, seed: int, n: int = 14, **kw):
    """A chain whose anchors are n exact-within-their-covariance closures (k, 39 - k), k = 2 .. n + 1."""
    rng = np.random.default_rng(seed + 100)
    track, true, travel = _noisy_track(err_scale, seed)
    chain = ClosureChain(track, max_leg_m=500.0, **kw)
    for k in range(2, n + 2):
        T = geo.inv(true[k]) @ true[39 - k] @ _perturb(np.eye(4), C_CLOSURE, rng, 1)[0]
        chain.add(k, 39 - k, T, C_CLOSURE, travel[k], travel[39 - k])
    return chain, track, true, travel


def test_the_legs_scale_follows_dr_s_real_error_and_the_chained_prior_then_covers_the_truth():
    scales = {}
    for m in (1.0, 5.0):
        chain, _track, true, travel = _anchored(m, seed=2, max_leg_sigma=100.0)
        # every anchor after the first checked; refused only early, while the scale was still learning
        assert chain.checks == 13 and chain.refused <= 2 and len(chain) == 14 - chain.refused
        scales[m] = chain.leg_sigma_scale
        # pairs off the anchors' diagonal (one submap apart on one pass): the truth inside the prior's 0.999 gate
        d2 = []
        for t in range(3, 15):
            cp = chain.prior(t, 39 - t - 1, travel[t], travel[39 - t - 1])
            delta = geo.se3_delta(cp.T_target_source, geo.inv(true[t]) @ true[39 - t - 1])[[0, 1, 5]]
            d2.append(delta @ np.linalg.solve(cp.covariance[np.ix_([0, 1, 5], [0, 1, 5])], delta))
        assert np.median(d2) < 16.27, (m, d2)
    # a random walk 5x the model's: the legs' sigma factor 5x (the linear legs' own ~4x of a random walk cancels)
    assert 3.5 < scales[5.0] / scales[1.0] < 7.0, scales
    assert scales[1.0] > 2.0  # a 60 m random-walk leg errs more than the model's fraction of it


def test_no_chained_prior_before_min_checks_and_a_contradicting_anchor_is_refused():
    rng = np.random.default_rng(7)
    track, true, travel = _noisy_track(1.0, seed=3)
    chain = ClosureChain(track, max_leg_m=500.0, min_checks=3)
    for k in range(2, 5):
        chain.add(k, 39 - k, geo.inv(true[k]) @ true[39 - k], C_CLOSURE, travel[k], travel[39 - k])
    assert chain.checks == 2 and chain.prior(6, 33, travel[6], travel[33]) is None
    chain.add(5, 34, geo.inv(true[5]) @ true[34], C_CLOSURE, travel[5], travel[34])
    assert chain.checks == 3 and chain.prior(6, 33, travel[6], travel[33]) is not None
    # a closure one sand wave off (15 m across): its neighbours' chained prior rejects it as an anchor
    T_wrong = geo.inv(true[6]) @ true[33] @ geo.make_T(np.eye(3), [0.0, 15.0, 0.0])
    assert not chain.add(6, 33, T_wrong, C_CLOSURE, travel[6], travel[33])
    assert chain.refused == 1 and len(chain) == 4
    assert chain.add(7, 32, geo.inv(true[7]) @ true[32], C_CLOSURE, travel[7], travel[32]) and len(chain) == 5
    with pytest.raises(ValueError, match="min_checks"):
        ClosureChain(track, 100.0, min_checks=-1)
