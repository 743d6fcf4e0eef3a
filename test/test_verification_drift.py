"""The shared DR drift model (verification/drift.py): accumulated uncertainty independent of how the track is cut
into submaps, prefix-sum accumulation against Monte Carlo compounding, and the back-end's marginals agreeing."""
from __future__ import annotations

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.drift import DriftConfig
from bathy_lc_ros.verification.drift import DriftModel, DriftScale, DriftTrack, dr_evidence, fit_dr_scales, mahalanobis2


def straight_track(length_m: float, spacing_m: float) -> list[np.ndarray]:
    n = int(round(length_m / spacing_m))
    return [geo.make_T(t=[k * spacing_m, 0.0, 0.0]) for k in range(n + 1)]


@pytest.mark.parametrize("spacing", [10.0, 25.0, 50.0])
def test_accumulated_sigma_does_not_depend_on_the_submap_spacing(spacing):
    """Issue: chaining 1 km gave 2.0 / 3.2 / 4.5 m at 10 / 25 / 50 m spacing; the model says 10 m (1 % at 1 km)."""
    from bathy_lc_ros.backend import PoseGraph
    from bathy_lc_ros.config.backend import BackendConfig

    cfg = DriftConfig(horizontal_fraction=0.01, reference_distance_m=1000.0, yaw_deg=1e-4, min_sigma_trans_m=1e-6,
                      min_sigma_rot_deg=1e-6)
    poses = straight_track(1000.0, spacing)
    track, pg = DriftTrack(DriftModel(cfg)), PoseGraph(BackendConfig(dr_bias=False), drift=cfg)  # the random walk
    for k, T in enumerate(poses):
        track.add(k, T, travelled_m=k * spacing)
        pg.add_submap(k, (k + 1) * 10**9, T, travelled_m=k * spacing)
    sig = np.sqrt(np.diag(track.relative_covariance(0, len(poses) - 1)))
    assert sig[0] == pytest.approx(10.0, rel=1e-3) and sig[1] == pytest.approx(10.0, rel=1e-3)
    marg = np.sqrt(np.diag(pg.marginal_covariance(len(poses) - 1)))  # the first pose is pinned: = relative
    assert marg[0] == pytest.approx(10.0, rel=1e-2) and marg[1] == pytest.approx(10.0, rel=1e-2)


def test_prefix_sums_match_monte_carlo_compounding_with_turns():
    rng = np.random.default_rng(0)
    model = DriftModel(DriftConfig(yaw_deg=2.0))
    poses, d = [np.eye(4)], 50.0
    for k in range(30):  # a line, a U-turn and a line back, with small heading changes
        yaw = np.pi if k == 15 else (0.05 if k % 4 == 0 else 0.0)
        poses.append(poses[-1] @ geo.make_T(geo.rot_z(yaw), [d, 0, 0]))
    track = DriftTrack(model)
    for k, T in enumerate(poses):
        track.add(k, T, travelled_m=k * d)
    i, j = 3, 28
    C = track.relative_covariance(i, j)
    L = np.linalg.cholesky(model.segment_covariance(d))
    deltas = []
    for _ in range(4000):
        T = poses[i].copy()
        for k in range(i + 1, j + 1):
            xi = L @ rng.standard_normal(6)
            T = T @ geo.inv(poses[k - 1]) @ poses[k] @ geo.make_T(geo.so3_exp(xi[3:]), xi[:3])
        deltas.append(geo.se3_delta(geo.inv(poses[i]) @ poses[j], geo.inv(poses[i]) @ T))
    Ce = np.cov(np.array(deltas).T)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), np.sqrt(np.diag(Ce)), rtol=0.06, atol=1e-4)
    A = geo.adjoint(geo.inv(poses[i]) @ poses[j])  # the inverse relative pose, in i's frame
    np.testing.assert_allclose(track.relative_covariance(j, i), A @ C @ A.T, atol=1e-9)
    # a yaw random walk makes the cross-track error grow faster than the along-track one on a straight line
    assert np.sqrt(C[1, 1]) > 1.3 * np.sqrt(C[0, 0]) or np.sqrt(C[0, 0]) > 1.3 * np.sqrt(C[1, 1])


def test_mahalanobis_of_a_known_offset():
    C = np.diag([4.0, 9.0, 1.0, 1e-4, 1e-4, 1e-4])
    assert mahalanobis2(np.array([2.0, 3.0, 0, 0, 0, 0]), C) == pytest.approx(2.0)


def _pair_covariances(rng, n):
    """n DR covariances of pairs from the drift model: random travel 200-3000 m, random turns between them."""
    track = DriftTrack(DriftModel(DriftConfig()))
    T = np.eye(4)
    for i in range(n + 1):
        T = T @ geo.make_T(geo.rot_z(rng.uniform(-np.pi, np.pi)), [rng.uniform(200, 3000), 0, 0])
        track.add(i, T)
    return [track.relative_covariance(0, i) for i in range(1, n + 1)]


@pytest.mark.parametrize("true_sigma", [0.6, 1.0, 2.0])
def test_drift_scale_recovers_how_far_dr_really_is_off(true_sigma):
    """Residuals drawn from true_sigma^2 x the model's covariance: the learned sigma scale is true_sigma
    (within 15 % after 60 closures; the median of a chi-square sample)."""
    rng = np.random.default_rng(7)
    est = DriftScale(min_closures=5, min_sigma=0.25, max_sigma=5.0)
    for C in _pair_covariances(rng, 60):
        est.add(rng.multivariate_normal(np.zeros(6), true_sigma ** 2 * C), C)
    assert est.sigma_scale == pytest.approx(true_sigma, rel=0.15)


def test_drift_scale_waits_holds_its_bounds_and_shrugs_off_one_wrong_closure():
    rng = np.random.default_rng(3)
    Cs = _pair_covariances(rng, 12)
    est = DriftScale(min_closures=5, min_sigma=0.5, max_sigma=3.0)
    for C in Cs[:4]:
        est.add(np.zeros(6), C)
    assert est.variance_scale == 1.0  # 4 < min_closures: the model as configured
    est.add(np.zeros(6), Cs[4])
    assert est.sigma_scale == 0.5  # DR exact: held at min_sigma
    big = DriftScale(min_closures=5, min_sigma=0.5, max_sigma=3.0)
    for C in Cs[:5]:
        big.add(10.0 * np.sqrt(np.diag(C)), C)  # 10 sigma in x, y, yaw each
    assert big.sigma_scale == 3.0
    one_wrong = DriftScale(min_closures=5, min_sigma=0.1, max_sigma=20.0)
    h = [0, 1, 5]
    for k, C in enumerate(Cs[:11]):
        delta = np.zeros(6)
        delta[h] = np.linalg.cholesky(C[np.ix_(h, h)]) @ np.r_[1.0, 0, 0] * (30.0 if k == 5 else 1.0)
        assert one_wrong.add(delta, C) == pytest.approx(900.0 if k == 5 else 1.0)  # d2 1, one at 900
    assert one_wrong.variance_scale == pytest.approx(1.0 / 2.366, rel=0.01)  # the median: the wrong one is ignored
    with pytest.raises(ValueError, match="not finite"):
        est.add(np.full(6, np.nan), Cs[0])
    with pytest.raises(ValueError, match="min_sigma"):
        DriftScale(min_closures=5, min_sigma=1.5, max_sigma=3.0)


def _walk_and_bias(rng, m):
    """(x, y, yaw) covariances of m closure pairs: a random walk over 100 m - 4 km of track and a bias part growing
    with the time apart squared (drift 1 cm/s over 1-60 min), and closures as uncertain as a 0.2x DR."""
    A = np.array([np.diag([rng.uniform(3.0, 20.0) ** 2] * 2 + [np.radians(rng.uniform(0.5, 2.0)) ** 2])
                  for _ in range(m)])
    Ab = np.array([np.diag([(0.01 * rng.uniform(60.0, 3600.0)) ** 2] * 2 + [0.0]) for _ in range(m)])
    B = np.array([np.diag([rng.uniform(0.5, 2.0) ** 2] * 2 + [np.radians(rng.uniform(0.1, 0.4)) ** 2])
                  for _ in range(m)])
    return A, Ab, B


@pytest.mark.parametrize("k_walk,k_bias", [(0.2, 0.2), (0.5, 0.15), (0.15, 0.6), (1.0, 1.0)])
def test_fit_dr_scales_recovers_both_parts_with_the_closures_own_noise(k_walk, k_bias):
    """Residuals drawn from k_walk^2 C_walk + k_bias^2 C_bias + C_closure: maximum likelihood recovers both factors
    within 35 % from 120 closures (one grid step is 10 %; the smaller part is the less certain)."""
    rng = np.random.default_rng(11)
    A, Ab, B = _walk_and_bias(rng, 120)
    D = np.array([rng.multivariate_normal(np.zeros(3), k_walk ** 2 * a + k_bias ** 2 * ab + b)
                  for a, ab, b in zip(A, Ab, B)])
    kw, kb = fit_dr_scales(D, A, Ab, B, 0.05, 2.0)
    assert kw == pytest.approx(k_walk, rel=0.35) and kb == pytest.approx(k_bias, rel=0.35)
    assert fit_dr_scales(D, A, np.zeros_like(Ab), B, 0.05, 2.0)[1] == 1.0  # no bias modelled: its factor stays 1


def test_fit_dr_scales_bounds_one_wrong_closure_and_bad_input():
    rng = np.random.default_rng(5)
    A, Ab, B = _walk_and_bias(rng, 15)
    D = np.array([rng.multivariate_normal(np.zeros(3), 0.09 * (a + ab) + b) for a, ab, b in zip(A, Ab, B)])
    k = fit_dr_scales(D, A, Ab, B, 0.05, 5.0)
    D_wrong = D.copy()
    D_wrong[4] = [60.0, -40.0, 0.1]  # one gross closure: its Mahalanobis² is capped, the fit barely moves
    kw, kb = fit_dr_scales(D_wrong, A, Ab, B, 0.05, 5.0)
    assert kw == pytest.approx(k[0], rel=0.35) and kb == pytest.approx(k[1], rel=0.35)
    assert fit_dr_scales(np.zeros((15, 3)), A, Ab, B, 0.1, 1.0) == (0.1, 0.1)  # DR exact: the floor
    assert fit_dr_scales(D * 100.0, A, Ab, B, 0.1, 1.0) == (1.0, 1.0)  # far worse than the model: the cap
    with pytest.raises(ValueError, match="deltas"):
        fit_dr_scales(np.zeros(3), A, Ab, B, 0.1, 1.0)
    with pytest.raises(ValueError, match="C_walk"):
        fit_dr_scales(D, A[:3], Ab, B, 0.1, 1.0)
    with pytest.raises(ValueError, match="min_sigma"):
        fit_dr_scales(D, A, Ab, B, 2.0, 1.0)


def test_dr_evidence_is_one_when_dr_is_exact_and_grows_with_its_error():
    rng = np.random.default_rng(9)
    _, _, B = _walk_and_bias(rng, 400)
    exact = np.array([rng.multivariate_normal(np.zeros(3), b) for b in B])  # closure noise only
    assert dr_evidence(exact, B) == pytest.approx(1.0, rel=0.15)
    off = exact + np.array([5.0, 0.0, 0.0])  # DR 5 m off at every pair: far beyond the closures' 0.5-2 m
    assert dr_evidence(off, B) > 5.0
    with pytest.raises(ValueError, match="dr_evidence"):
        dr_evidence(exact, B[:3])
