"""Closure verification on synthetic seabeds with known truth: surfaces, fit cost, information / NEES, degeneracy,
the terrain-correlation landscape, distortion-aware refinement and the whole PairVerifier decision."""
from __future__ import annotations

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.detection.consistency import consistency_rms
from bathy_lc_ros.verification.fit import fit_difference, fit_score
from bathy_lc_ros.verification.information import constraint_information
from bathy_lc_ros.verification.landscape import correlation_search, local_minima, shift_landscape
from bathy_lc_ros.verification.refine import refine_with_distortion, undistort
from bathy_lc_ros.verification.surface import build_surface

ROUGH = lambda x, y: 3 * np.sin(x / 13.0 + 0.3) * np.cos(y / 9.0) + 2 * np.sin(x / 37.0 + y / 23.0) \
    + 0.8 * np.sin(x / 5.3 - y / 7.1)  # noqa: E731
WAVES = lambda x, y: 1.5 * np.sin(2 * np.pi * x / 25.0)  # noqa: E731  crests along y, 25 m apart
TRENCH = lambda x, y: -3.0 * np.exp(-((x - 0.3 * y) / 15.0) ** 2)  # noqa: E731
FLAT = lambda x, y: 0.02 * np.sin(x / 3.0)  # noqa: E731


def cloud(f, rng, T_world=np.eye(4), n=8192, radius=100.0, noise=0.05):
    """(n, 3) points of z = f(x, y) over a disc around T_world's origin, in T_world's frame."""
    r, a = radius * np.sqrt(rng.random(n)), rng.random(n) * 2 * np.pi
    W = geo.transform_points(T_world, np.c_[r * np.cos(a), r * np.sin(a), np.zeros(n)])
    W[:, 2] = f(W[:, 0], W[:, 1]) + rng.normal(0, noise, n)
    return geo.transform_points(geo.inv(T_world), W)


def test_surface_normals_of_a_tilted_plane():
    rng = np.random.default_rng(0)
    P = cloud(lambda x, y: 0.1 * x - 0.05 * y, rng, noise=0.0)
    S = build_surface(P)
    n_true = np.array([-0.1, 0.05, 1.0]) / np.linalg.norm([-0.1, 0.05, 1.0])
    assert np.allclose(S.normals, n_true, atol=1e-6) and np.all(S.planarity > 0.999)


def test_fit_cost_tells_half_a_metre_from_none_where_gridded_heights_cannot():
    """The issue's example: two disjoint halves of one cloud at zero error; the gridded-height measure (2 m cells,
    1 point per cell) scores ~0.25 m at the truth, the point-to-plane fit ~the noise."""
    rng = np.random.default_rng(1)
    P = cloud(ROUGH, rng, n=16384)
    A, B = P[::2], P[1::2]
    S = build_surface(A)
    at_truth = fit_score(S, B, np.eye(4))
    off = fit_score(S, B, geo.make_T(t=[0.5, 0.0, 0.0]))
    grid0 = consistency_rms(A, B, 2.0, 1).rms
    grid1 = consistency_rms(A, geo.transform_points(geo.make_T(t=[0.5, 0, 0]), B), 2.0, 1).rms
    assert at_truth.rms < 0.1 and off.cost > 1.8 * at_truth.cost  # noise 0.07 m vs 0.5 m x the RMS slope
    assert grid0 > 2 * at_truth.rms and grid1 < 1.25 * grid0, (grid0, grid1)  # the gridded measure barely moves


def naive_fit_difference(S, P, T_a, T_b, tau, max_dist, cluster_m):
    """Reference twin of fit_difference: brute-force nearest target point, Python loops over the cells."""
    def e(T):
        Q = geo.transform_points(T, P)
        d = np.linalg.norm(Q[:, None, :] - S.points[None, :, :], axis=2)
        j = d.argmin(1)
        r = np.einsum("ni,ni->n", Q - S.points[j], S.normals[j])
        return np.where(d[np.arange(len(P)), j] <= max_dist, np.minimum(r * r, tau * tau), np.nan)
    ea, eb = e(T_a), e(T_b)
    both = ~np.isnan(ea) & ~np.isnan(eb)
    d = (eb - ea)[both]
    cells = {}
    for p, x in zip(P[both], d):
        cells.setdefault((int(np.floor(p[0] / cluster_m)), int(np.floor(p[1] / cluster_m))), []).append(x)
    mean = d.mean()
    se = np.sqrt(sum(sum(x - mean for x in v) ** 2 for v in cells.values())) / len(d)
    return mean, se, len(d)


def test_fit_difference_matches_its_naive_twin_and_its_z_is_calibrated():
    """Against a brute-force twin (values to 1e-9); under the null (horizontal shifts of a noisy plane fit equally
    well) z is about standard normal over seeds; half a metre on rough seabed is far beyond chance."""
    rng = np.random.default_rng(0)
    A, B = cloud(ROUGH, rng, n=3000), cloud(ROUGH, rng, n=1500)
    S = build_surface(A)
    T_b = geo.make_T(geo.rot_z(0.01), [0.5, -0.3, 0.0])
    d = fit_difference(S, B, np.eye(4), T_b, 1.0, 3.0, 10.0)
    mean, se, n = naive_fit_difference(S, B, np.eye(4), T_b, 1.0, 3.0, 10.0)
    assert d.n == n > 1000 and abs(d.mean - mean) < 1e-9 and abs(d.se - se) < 1e-9
    assert d.z > 10  # 0.5 m off on rough seabed
    zs = []
    for seed in range(20):
        r = np.random.default_rng(100 + seed)
        P = cloud(lambda x, y: 0.0 * x, r, noise=0.15)
        S, Q = build_surface(P[::2]), P[1::2]
        zs.append(fit_difference(S, Q, geo.make_T(t=[10.0, 0, 0]), geo.make_T(t=[0, 10.0, 0]), 1.0, 3.0, 10.0).z)
    zs = np.asarray(zs)
    assert abs(zs.mean()) < 0.7 and 0.5 < zs.std() < 1.6, zs.round(2)


def test_covariance_is_consistent_for_independent_noise_nees_near_6():
    """Monte Carlo: GICP-free Gauss-Newton is not needed; the information at the true pose predicts the spread of
    the point-to-plane least-squares solution. One GN step from the truth per noise draw gives the estimate."""
    from bathy_lc_ros.verification.information import residual_jacobians

    rng = np.random.default_rng(2)
    truth = ROUGH
    A = build_surface(cloud(truth, rng, n=8192, noise=0.0))
    nees = []
    for k in range(40):
        B = cloud(truth, rng, n=4096, noise=0.1)
        r, J, _ = residual_jacobians(A, B, np.eye(4), 3.0, 1.0)
        xi = -np.linalg.solve(J.T @ J, J.T @ r)  # the least-squares pose from this draw
        ci = constraint_information(A, B, np.eye(4), min_effective_slope=0.0)
        # the estimate's error is xi (the truth is the identity); NEES against the predicted covariance
        nees.append(float(xi @ np.linalg.solve(ci.covariance, xi)))
    assert 3.5 < np.mean(nees) < 9.0, np.mean(nees)


@pytest.mark.parametrize("name, f, weak", [("rough", ROUGH, 0), ("waves", WAVES, 1), ("trench", TRENCH, 1),
                                           ("flat", FLAT, 3)])
def test_weak_directions_match_the_seabed(name, f, weak):
    rng = np.random.default_rng(3)
    S = build_surface(cloud(f, rng))
    ci = constraint_information(S, cloud(f, rng), np.eye(4))
    assert ci.weak_directions.shape[1] == weak, ci.effective_slopes
    if name == "waves":  # the weak direction is along the crests (y)
        v = ci.weak_directions[:, 0]
        assert abs(v[1]) > 0.9
    if name == "rough":
        assert ci.horizontal_sigmas_m[1] < 0.05
    else:
        assert ci.horizontal_sigmas_m[1] > 50.0  # inflated: a back-end cannot be pulled along it


LOW = lambda x, y: 0.35 * np.sin(x / 11.0 + 0.4) + 0.3 * np.cos(y / 9.0 - 0.2) + 0.15 * np.sin((x + y) / 5.0)  # noqa: E731


def test_low_relief_keeps_its_scaled_data_covariance_and_relief_free_seabed_stays_inflated():
    """Weak directions above inflate_below_slope: the data covariance scaled by weak_sigma_scale as a whole (no
    100 m inflation); below it (FLAT: slopes < 0.01): inflated as before."""
    rng = np.random.default_rng(5)
    S, B = build_surface(cloud(LOW, rng)), cloud(LOW, rng)
    plain = constraint_information(S, B, np.eye(4), min_effective_slope=0.0)  # no direction weak
    old = constraint_information(S, B, np.eye(4), min_effective_slope=0.035)
    new = constraint_information(S, B, np.eye(4), min_effective_slope=0.035, weak_sigma_scale=2.5,
                                 inflate_below_slope=0.015)
    assert 0.015 < new.effective_slopes[0] < 0.035 and new.weak_directions.shape[1] >= 1
    assert old.horizontal_sigmas_m[1] > 50.0
    np.testing.assert_allclose(new.covariance, 2.5 ** 2 * plain.covariance, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(new.information, plain.information, rtol=1e-9)  # the information is the data's
    assert new.horizontal_sigmas_m[1] < 1.0
    Sf, Bf = build_surface(cloud(FLAT, rng)), cloud(FLAT, rng)
    flat = constraint_information(Sf, Bf, np.eye(4), min_effective_slope=0.035, weak_sigma_scale=2.5,
                                  inflate_below_slope=0.015)
    assert flat.effective_slopes[2] < 0.015 and flat.horizontal_sigmas_m[0] > 50.0


def test_weak_ramp_scales_the_covariance_smoothly_above_the_threshold():
    """Between min_effective_slope and weak_ramp_slope the scale falls log-linearly from weak_sigma_scale to 1:
    at the geometric middle of the two the covariance is weak_sigma_scale (sigma) times the plain one; at or above
    weak_ramp_slope it is the plain one."""
    rng = np.random.default_rng(5)
    S, B = build_surface(cloud(LOW, rng)), cloud(LOW, rng)
    plain = constraint_information(S, B, np.eye(4), min_effective_slope=0.0)
    s0 = float(plain.effective_slopes[0])
    kw = dict(min_effective_slope=s0 / 2.0, weak_sigma_scale=2.5, inflate_below_slope=0.0)
    mid = constraint_information(S, B, np.eye(4), weak_ramp_slope=2.0 * s0, **kw)  # s0 halfway in log
    np.testing.assert_allclose(mid.covariance, 2.5 * plain.covariance, rtol=1e-9, atol=1e-12)  # sigma x sqrt(2.5)
    above = constraint_information(S, B, np.eye(4), weak_ramp_slope=0.9 * s0, **kw)
    np.testing.assert_allclose(above.covariance, plain.covariance, rtol=1e-9, atol=1e-12)
    off = constraint_information(S, B, np.eye(4), weak_ramp_slope=0.0, **kw)
    np.testing.assert_allclose(off.covariance, plain.covariance, rtol=1e-9, atol=1e-12)


def test_landscape_finds_the_wavelength_alternatives_of_periodic_seabed():
    rng = np.random.default_rng(4)
    T_s = geo.make_T(t=[30.0, 20.0, 0.0])
    A = cloud(WAVES, rng)
    B_in_A = geo.transform_points(T_s, cloud(WAVES, rng, T_s))  # registered correctly
    land = shift_landscape(A, B_in_A, 2.0, 60.0)
    c0 = land.cost[len(land.shifts_y) // 2, len(land.shifts_x) // 2]
    alts = local_minima(land, 3.0, 3 * c0 + 1e-3, limit=10)
    # every alternative is a whole number of wavelengths across the crests (any distance along them)
    assert len(alts) >= 3 and all(abs((a.shift[0] + 12.5) % 25.0 - 12.5) <= 2.0 for a in alts), alts
    assert any(abs(a.shift[0]) >= 23.0 for a in alts) and any(abs(a.shift[1]) >= 10.0 for a in alts)
    rough = shift_landscape(A := cloud(ROUGH, rng), geo.transform_points(T_s, cloud(ROUGH, rng, T_s)), 2.0, 60.0)
    c0 = rough.cost[len(rough.shifts_y) // 2, len(rough.shifts_x) // 2]
    assert not local_minima(rough, 3.0, 1.5 * c0 + 1e-3)  # nothing fits nearly as well
    j, i = np.unravel_index(np.nanargmin(rough.cost), rough.cost.shape)
    assert (rough.shifts_x[i], rough.shifts_y[j]) == (0.0, 0.0)
    assert A.shape == (8192, 3)


def _height_variance_naive(A, B, cell):
    """Reference for one landscape value: variance of the gridded height difference over the common cells."""
    def grid(P):
        g = {}
        for key, z in zip(map(tuple, np.floor(P[:, :2] / cell).astype(int)), P[:, 2]):
            g.setdefault(key, []).append(z)
        return {k: np.mean(v) for k, v in g.items()}
    ga, gb = grid(A), grid(B)
    d = np.array([ga[k] - gb[k] for k in ga.keys() & gb.keys()])
    return float(d.var()), len(d)


def test_correlation_search_finds_a_far_off_pose_in_the_gicp_basin():
    """DR 72 m and 4 deg off on rough seabed: the best peak of the search (turns of 2 deg, shifts within 100 m)
    lies within GICP's basin of the truth; the peak's cost equals a brute-force evaluation at its pose."""
    rng = np.random.default_rng(6)
    T_true = geo.make_T(geo.rot_z(0.7), [40.0, 15.0, 0.0])
    A, Ps = cloud(ROUGH, rng), cloud(ROUGH, rng, T_true)
    T_dr = geo.make_T(geo.rot_z(np.radians(4.0)), [60.0, -40.0, 0.0]) @ T_true
    peaks = correlation_search(A, Ps, T_dr, 100.0, yaws_deg=np.arange(-6.0, 6.1, 2.0), limit=3)
    assert len(peaks) == 3 and peaks[0].cost <= peaks[1].cost <= peaks[2].cost
    err_m, err_deg = geo.pose_error(peaks[0].T_target_source, T_true)
    assert err_m < 3.0 and err_deg < 1.5, (err_m, err_deg)
    assert peaks[0].yaw_deg == -4.0 and peaks[0].contrast > 10.0
    flat = correlation_search(cloud(FLAT, rng), cloud(FLAT, rng, T_true), T_dr, 100.0, limit=1)
    assert flat and flat[0].contrast < 2.0  # nothing stands out on a flat bed
    var, n = _height_variance_naive(A, geo.transform_points(peaks[0].T_target_source, Ps), 2.0)
    assert abs(var - peaks[0].cost) < 0.05 * var + 1e-3 and abs(n - peaks[0].overlap) <= 0.05 * n
    # a filter that rejects the true basin (e.g. a DR gate) leaves only worse peaks
    far = correlation_search(A, Ps, T_dr, 100.0, yaws_deg=[-4.0, -2.0, 0.0], limit=3,
                             plausible=lambda T: geo.pose_error(T, T_true)[0] > 10.0)
    assert all(geo.pose_error(p.T_target_source, T_true)[0] > 10.0 for p in far)
    assert all(p.cost > peaks[0].cost for p in far)


def distorted_pair(f, b, k, rng):
    """Target and source submaps sheared by b and stretched by k along their own tracks (55 deg apart)."""
    T_t = geo.make_T(geo.rot_z(0.0), [0, 0, -20])
    T_s = geo.make_T(geo.rot_z(np.radians(55)), [40, 30, -20])

    def dr(P):
        P = P.copy()
        P[:, 1] += b * P[:, 0]
        P[:, 0] *= 1 + k
        return P

    return dr(cloud(f, rng, T_t, noise=0.1)), dr(cloud(f, rng, T_s, noise=0.1)), geo.inv(T_t) @ T_s


def test_distortion_refinement_recovers_the_shear_and_the_true_pose():
    from bathy_lc_ros.config.detection import RegistrationConfig
    from bathy_lc_ros.detection.registration import gicp_align

    rng = np.random.default_rng(5)
    b, k = np.radians(1.2), 0.012
    f = lambda x, y: WAVES(0.94 * x + 0.34 * y, 0) + 0.5 * np.sin(x / 31 + y / 17)  # noqa: E731
    Pt, Ps, T_true = distorted_pair(f, b, k, rng)
    T0 = T_true @ geo.make_T(geo.rot_z(0.01), [1.0, -1.0, 0.2])
    rigid = gicp_align(Ps, Pt, T0, RegistrationConfig()).T_target_source
    S = build_surface(Pt)
    rf = refine_with_distortion(S.points, S.normals, Ps, rigid)
    e_rigid, e_ref = geo.pose_error(rigid, T_true), geo.pose_error(rf.T_target_source, T_true)
    assert e_ref[0] < 0.6 and e_ref[0] < 0.7 * e_rigid[0] and e_ref[1] < 0.8 * e_rigid[1], (e_rigid, e_ref)
    assert abs(np.degrees(rf.shear) - 1.2) < 0.3
    # its data covariance (what the back-end gets, x distortion_sigma_scale 3): the error within 3 such sigmas
    sb, sk = 3.0 * np.sqrt(np.diag(rf.distortion_cov))
    assert abs(rf.shear - b) < 3 * sb and abs(rf.stretch - k) < 3 * sk and sb < np.radians(0.5), (sb, sk)
    # no distortion: nothing to undo, the pose stays
    Pt, Ps, T_true = distorted_pair(ROUGH, 0.0, 0.0, rng)
    S = build_surface(Pt)
    rf = refine_with_distortion(S.points, S.normals, Ps, T_true)
    assert geo.pose_error(rf.T_target_source, T_true)[0] < 0.15 and abs(rf.shear) < np.radians(0.15)
    assert np.allclose(undistort(np.array([[10.0, 0.0, 0.0]]), 0.1, 0.0), [[10.0, -1.0, 0.0]])


def test_cluster_robust_covariance_covers_a_smooth_vertical_misfit_on_low_relief():
    """Smooth 0.1 m vertical misfits (depth drift, tide, roll) over a gently sloping seabed pull the least-squares
    pose sideways far more than independent noise would; over random draws the independent-residual covariance is
    over-confident (mean NEES 19), the cluster-robust one is not (2.3)."""
    from bathy_lc_ros.verification.information import residual_jacobians

    rng = np.random.default_rng(8)
    low = lambda x, y: 0.8 * np.sin(x / 19.0) * np.cos(y / 23.0) + 0.5 * np.sin(x / 41.0 + y / 11.0)  # noqa: E731
    A = build_surface(cloud(low, rng, noise=0.02))
    n_ind, n_rob = [], []
    for _ in range(12):
        k = rng.uniform(2 * np.pi / 80, 2 * np.pi / 30, (3, 2)) * rng.choice([-1, 1], (3, 2))
        ph = rng.uniform(0, 2 * np.pi, 3)
        misfit = lambda x, y: sum(0.06 * np.sin(k[i, 0] * x + k[i, 1] * y + ph[i]) for i in range(3))  # noqa
        B = cloud(lambda x, y: low(x, y) + misfit(x, y), rng, n=4096, noise=0.02)
        r, J, _ = residual_jacobians(A, B, np.eye(4), 3.0, 1.0)
        xi = -np.linalg.solve(J.T @ J, J.T @ r)  # the fit's error (the truth is the identity)
        indep = constraint_information(A, B, np.eye(4), min_effective_slope=0.0)
        robust = constraint_information(A, B, np.eye(4), min_effective_slope=0.0, cluster_m=10.0)
        n_ind.append(float(xi @ np.linalg.solve(indep.covariance, xi)))
        n_rob.append(float(xi @ np.linalg.solve(robust.covariance, xi)))
        assert np.all(np.linalg.eigvalsh(robust.covariance - indep.covariance) > -1e-9)  # never more certain
    assert np.mean(n_ind) > 12.0 and np.mean(n_rob) < 9.0, (np.mean(n_ind), np.mean(n_rob))  # 19 vs 2.3 here


def test_normal_noise_information_matches_a_monte_carlo_twin():
    """The closed form of E[dJ^T dJ] for tangent tilts of variance tilt_var / 2 per direction, against sampling,
    for the pose columns and the distortion (shear, stretch) columns of a turned target."""
    from bathy_lc_ros.geometry import rpy_to_R
    from bathy_lc_ros.verification.information import jacobian_maps, normal_noise_information
    rng = np.random.default_rng(3)
    P = rng.normal(0, 30, (5, 3))
    m = rng.normal(0, 0.05, (5, 3)) + [0, 0, 1]
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    v = rng.uniform(0.001, 0.01, 5)
    R = rpy_to_R(0.01, -0.02, 0.7)
    xq = rng.normal(0, 40, 5)
    N = normal_noise_information(jacobian_maps(P, R, xq), m, v)
    S = np.zeros((8, 8))
    draws = 40000
    for p, mi, vi, x in zip(P, m, v, xq):
        a = np.cross(mi, [1.0, 0, 0]); a /= np.linalg.norm(a); b = np.cross(mi, a)  # tangent basis
        g = rng.normal(0, np.sqrt(vi / 2), (draws, 2))
        dm = g[:, :1] * a + g[:, 1:] * b
        dn = dm @ R.T  # the same tilt in the target frame
        dJ = np.hstack([dm, np.cross(p, dm), (-p[0] * dm[:, 1] + x * dn[:, 1])[:, None],
                        (-p[0] * dm[:, 0] + x * dn[:, 0])[:, None]])
        S += dJ.T @ dJ / draws
    np.testing.assert_allclose(N, S, atol=0.03 * np.abs(S).max())
    np.testing.assert_allclose(N[:6, :6], normal_noise_information(jacobian_maps(P), m, v), atol=1e-12)


def test_quadric_noise_matches_a_least_squares_twin_and_does_not_read_curvature_as_noise():
    """Per-neighbourhood quadric residual variance against numpy's lstsq; on 8 m sand waves (0.15 m noise) its mean
    is the noise's, where a plane's lambda_min (even with its k / (k - 3)) reads the crests' curvature as noise."""
    from bathy_lc_ros.verification.surface import _pca_planes, _quadric_noise
    rng = np.random.default_rng(5)
    f = lambda x, y: 0.5 * np.sin(2 * np.pi * x / 8.0) + 0.002 * y  # noqa: E731
    S = build_surface(cloud(f, rng, radius=60.0, noise=0.15))
    _, nb = S.tree.query(S.points, k=12)
    N = S.points[nb]
    lam, n = _pca_planes(N)
    q = _quadric_noise(N, n)
    for i in range(0, len(N), 997):  # the naive twin
        a = np.cross(n[i], [1.0, 0, 0] if abs(n[i, 0]) < 0.9 else [0, 1.0, 0]); a /= np.linalg.norm(a)
        b = np.cross(n[i], a)
        Q = N[i] - N[i].mean(axis=0)
        u, v, w = Q @ a, Q @ b, Q @ n[i]
        X = np.c_[np.ones(12), u, v, u * u, u * v, v * v]
        rss = np.sum((w - X @ np.linalg.lstsq(X, w, rcond=None)[0]) ** 2)
        assert q[i] == pytest.approx(rss / 6, rel=1e-6, abs=1e-12)
    assert np.sqrt(q.mean()) == pytest.approx(0.15, rel=0.08)
    assert np.sqrt(np.mean(lam[:, 0] * 12 / 9)) > 1.15 * 0.15  # the plane: curvature read as noise (0.185 m)


def test_debiased_normals_give_the_relief_s_information_whatever_the_noise():
    """Gentle relief (slopes ~0.02-0.03) under 0.05 m and 0.2 m noise. With the 12-neighbour normals the effective
    horizontal slopes grow with the noise (tilt that is noise, not relief); with 32-neighbour normals and their
    noise taken out (info_k) they stay near those of the exact normals (the relief's gradient), at both noises; with
    12-neighbour normals debiased too."""
    f = lambda x, y: 0.6 * np.sin(x / 23.0) + 0.5 * np.cos(y / 19.0 + 0.4)  # noqa: E731
    def grad_normals(P):
        gx, gy = 0.6 / 23.0 * np.cos(P[:, 0] / 23.0), -0.5 / 19.0 * np.sin(P[:, 1] / 19.0 + 0.4)
        n = np.c_[-gx, -gy, np.ones(len(P))]
        return n / np.linalg.norm(n, axis=1, keepdims=True)
    out = {}
    for noise in (0.05, 0.2):
        rng = np.random.default_rng(11)
        A, B = cloud(f, rng, noise=noise), cloud(f, rng, noise=noise)
        S = build_surface(A)
        exact = S._replace(normals=grad_normals(A))
        slope = lambda surf, k: constraint_information(surf, B[::2], np.eye(4), info_k=k).effective_slopes[:3]  # noqa: E731
        out[noise] = (slope(S, 0), slope(S, 32), slope(exact, 0), slope(S, 12))
    for noise, (raw, debiased, ref, debiased12) in out.items():
        np.testing.assert_allclose(debiased, ref, rtol=0.1, err_msg=f"noise {noise}")
        # 12 neighbours (the fit surface's scale): the two weakest within 10 %, the third within 20 % (0.2 m noise:
        # the quadric's 6 degrees of freedom under-read the noise a little)
        np.testing.assert_allclose(debiased12[:2], ref[:2], rtol=0.1, err_msg=f"noise {noise}, 12 neighbours")
        np.testing.assert_allclose(debiased12, ref, rtol=0.2, err_msg=f"noise {noise}, 12 neighbours")
    assert out[0.2][0][0] > 1.8 * out[0.2][2][0]  # raw 12-neighbour slopes at 0.2 m: mostly noise
    assert out[0.2][1][0] < 1.3 * out[0.05][1][0]  # debiased: about the same at both noises
    ci = constraint_information(S, B[::2], np.eye(4), info_k=32, distortion_sigmas=(0.02, 0.01), cluster_m=10.0)
    assert np.all(np.isfinite(ci.covariance)) and np.linalg.eigvalsh(ci.covariance).min() > 0  # with distortion too


def test_distortion_of_two_differently_sheared_submaps_is_the_drift_gain_s_common_fit():
    """A drift c (m/s, world) shears and stretches each submap by its own heading's share, (Rz(-psi) c) / u, on top
    of the course bias and scale error; the refinement fits one (shear, stretch) to both. The back-end's measurement
    model (backend/dr_bias.py distortion_drift_gain) predicts most of that common fit; the bias alone does not. (Not
    all: the isotropic part of the two submaps' difference, which no common distortion explains, leaks into the fit
    as the relief's slopes weight it; here a third of the shear's share stays.)"""
    from bathy_lc_ros.backend.dr_bias import distortion_drift_gain

    rng = np.random.default_rng(11)
    b, k, u, c = np.radians(1.0), 0.01, 2.0, np.array([0.03, -0.025])
    yaw_t, yaw_s = 0.0, np.radians(55.0)
    T_t = geo.make_T(geo.rot_z(yaw_t), [0, 0, -20])
    T_s = geo.make_T(geo.rot_z(yaw_s), [40, 30, -20])

    def dr(P, yaw):  # the submap as DR saw it: its own shear and stretch along its track
        cb = geo.rot_z(-yaw)[:2, :2] @ c / u
        P = P.copy()
        P[:, 1] += (b + cb[1]) * P[:, 0]
        P[:, 0] *= 1 + k + cb[0]
        return P

    Pt, Ps = dr(cloud(ROUGH, rng, T_t, noise=0.05), yaw_t), dr(cloud(ROUGH, rng, T_s, noise=0.05), yaw_s)
    S = build_surface(Pt)
    rf = refine_with_distortion(S.points, S.normals, Ps, geo.inv(T_t) @ T_s, sigma_shear=0.05, sigma_stretch=0.05)
    G = distortion_drift_gain(yaw_s, u, yaw_t, u)
    predicted = np.array([b, k]) + G @ c
    measured = np.array([rf.shear, rf.stretch])
    naive = np.abs(measured - [b, k])
    print(f"measured {measured}, predicted {predicted}, bias alone {[b, k]}")
    assert np.all(naive > np.array([np.radians(0.3), 0.003]))  # the drift's share is not negligible here
    assert np.all(np.abs(measured - predicted) < 0.4 * naive), (measured, predicted)
    # anti-parallel submaps: the drift's shares cancel in the fit's common value, which is then ill-defined
    assert distortion_drift_gain(0.0, u, np.radians(175.0), u) is None
    assert distortion_drift_gain(0.0, u, np.radians(90.0), u) is not None
