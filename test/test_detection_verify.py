"""PairVerifier decisions on synthetic seabeds with known truth: a good closure is accepted with an honest pose,
periodic seabed with DR uncertainty larger than its wavelength is ambiguous (and not when DR pins the wavelength),
flat seabed is degenerate, a pose DR cannot explain is dr_implausible."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.detection import DetectionConfig, VerificationConfig
from bathy_lc_ros.detection.matching import Matches
from bathy_lc_ros.detection.verify import PairVerifier
from bathy_lc_ros.types import Submap, SubmapFeatures
from bathy_lc_ros.verification.surface import build_surface
from test_verification_registration import FLAT, ROUGH, cloud

EGG = lambda x, y: 1.2 * np.sin(2 * np.pi * x / 25.0) + 1.2 * np.sin(2 * np.pi * y / 25.0)  # noqa: E731


def pair(f, dr_error, seed=0, yaw_err_deg=0.5):
    """Target at the origin, source 40 m away; the source's DR pose is off by ``dr_error`` (x, y) and a yaw error.
    Keypoints: every 40th point, matched to the target point nearest its true position (true correspondences)."""
    rng = np.random.default_rng(seed)
    T_t = geo.make_T(geo.rot_z(0.2), [0.0, 0.0, -30.0])
    T_s = geo.make_T(geo.rot_z(1.1), [40.0, 15.0, -30.0])
    Pt, Ps = cloud(f, rng, T_t), cloud(f, rng, T_s)
    E = geo.make_T(geo.rot_z(np.radians(yaw_err_deg)), [dr_error[0], dr_error[1], 0.0])
    t = Submap(0, 10**9, T_t, 0, 0, Pt.astype(np.float32), 0.0)
    s = Submap(1, 2 * 10**9, E @ T_s, 0, 0, Ps.astype(np.float32), 3000.0)
    T_true = geo.inv(T_t) @ T_s
    ks = np.arange(0, len(Ps), 40)
    from scipy.spatial import cKDTree
    _, kt = cKDTree(Pt).query(geo.transform_points(T_true, Ps[ks]))
    s.features = SubmapFeatures(Ps[ks].astype(np.float32), np.ones(len(ks), np.float32), np.eye(len(ks), 4))
    t.features = SubmapFeatures(Pt[kt].astype(np.float32), np.ones(len(kt), np.float32), np.eye(len(kt), 4))
    m = Matches(np.arange(len(ks)), np.arange(len(kt)), np.zeros(len(ks)))
    return s, t, m, T_true


def verify(s, t, m, sigma_dr, gicp_iterations=None, **vkw):
    cfg = DetectionConfig(verification=VerificationConfig(**vkw))
    if gicp_iterations is not None:
        cfg = replace(cfg, registration=replace(cfg.registration, max_iterations=gicp_iterations))
    C = np.diag([sigma_dr ** 2, sigma_dr ** 2, 1.0, 1e-4, 1e-4, np.radians(1.0) ** 2])
    return PairVerifier(cfg).verify(s, t, m, m.num_matches if m is not None else 0, C,
                                    build_surface(np.asarray(t.points, float)))


def test_rough_seabed_closure_is_accepted_with_an_honest_pose():
    s, t, m, T_true = pair(ROUGH, (8.0, -5.0))
    v = verify(s, t, m, 15.0)
    assert v.status == "closure", v.status
    err_m, err_deg = geo.pose_error(v.closure.T_target_source, T_true)
    assert err_m < 0.3 and err_deg < 0.3
    delta = geo.se3_delta(v.closure.T_target_source, T_true)
    assert delta @ np.linalg.solve(v.closure.covariance, delta) < 22.5  # the truth lies inside the covariance


def test_periodic_seabed_is_ambiguous_unless_dr_pins_the_wavelength():
    s, t, m, T_true = pair(EGG, (9.0, -6.0))
    loose = verify(s, t, None, 30.0)  # DR alone (GICP from the DR pose), sigma larger than the 25 m wavelength
    assert loose.status == "ambiguous", loose.status
    tight = verify(s, t, m, 3.0)  # the true matches, and DR says +-3 m: the neighbouring crests are implausible
    assert tight.status == "closure", tight.status
    assert geo.pose_error(tight.closure.T_target_source, T_true)[0] < 0.5


def test_flat_seabed_is_degenerate():
    """GICP creeps over a flat seabed (never settles) or settles where nothing constrains it horizontally."""
    s, t, m, _ = pair(FLAT, (5.0, 2.0))
    assert verify(s, t, m, 15.0).status in ("degenerate", "gicp_not_converged")


def test_a_pose_dr_cannot_explain_is_rejected():
    s, t, m, _ = pair(ROUGH, (30.0, 20.0))  # the learned matches say 36 m from DR; DR says +-2 m
    v = verify(s, t, m, 2.0, try_dr_prior=False)
    assert v.status == "dr_implausible", v.status


def test_far_off_dr_without_matches_closes_through_the_correlation_search():
    """DR 72 m off and no learned matches. Without GICP from DR only the correlation peaks give GICP the true
    basin; with it, GICP from DR settles 52 m off, the ambiguity search finds the true basin fitting far better and
    verifies that instead. Correlation search off and no DR hypothesis: nothing to refine."""
    s, t, _, T_true = pair(ROUGH, (60.0, -40.0))
    for kw in ({"try_dr_prior": False}, {}):
        v = verify(s, t, None, 30.0, **kw)
        assert v.status == "closure", (kw, v.status)
        assert v.best.origin.startswith("correlation" if kw else "landscape"), v.best.origin
        err_m, err_deg = geo.pose_error(v.closure.T_target_source, T_true)
        assert err_m < 0.3 and err_deg < 0.3
    assert verify(s, t, None, 30.0, try_dr_prior=False, correlation_hypotheses=0).status == "ransac_failed"


@pytest.mark.parametrize("f", [ROUGH])
def test_no_matches_and_no_dr_hypothesis_is_ransac_failed(f):
    s, t, _, _ = pair(f, (1.0, 1.0))
    assert verify(s, t, None, 10.0, try_dr_prior=False, correlation_hypotheses=0).status == "ransac_failed"


def test_weak_closures_must_be_unique_by_a_wider_margin():
    """The ambiguity decision (pure logic): a landscape minimum within landscape_ambiguity_ratio (1.2) is ambiguous
    for every closure; one within weak_landscape_ratio (2.0) only for a weak one (sigma > weak_closure_sigma_m,
    1.5 m); nan (no landscape searched: DR pins it) passes; a rival always makes it ambiguous."""
    from bathy_lc_ros.verification.information import ConstraintInformation
    v = PairVerifier(DetectionConfig())

    def info(sigma_max):
        return ConstraintInformation(np.eye(6), np.eye(6), 0.1, 100, np.ones(6), np.zeros((6, 0)), 50.0,
                                     np.array([0.5, sigma_max]))
    strong, weak = info(1.2), info(1.8)
    assert not v.ambiguous(strong, None, 1.5) and v.ambiguous(weak, None, 1.5)
    assert v.ambiguous(strong, None, 1.1) and v.ambiguous(weak, None, 1.1)
    assert not v.ambiguous(weak, None, 2.5) and not v.ambiguous(weak, None, float("inf"))
    assert not v.ambiguous(weak, None, float("nan"))
    assert v.ambiguous(strong, None, 1.5, strict=True)  # found by the correlation search: the wider margin too
    assert v.ambiguous(strong, object(), float("inf"))


def shear(P, b):
    """Submap points (N, 3) as DR builds them when a lateral drift of b rad per metre travelled (a current the DVL
    does not see) bends the track: (x, y) -> (x, y + b x), x forward. It flips sign with the heading."""
    P = np.array(P, dtype=float, copy=True)
    P[:, 1] += b * P[:, 0]
    return P


def test_submaps_sheared_by_a_current_pass_the_dr_gate_with_the_distortion_allowance():
    """Opposite headings and a 2 deg world-fixed lateral drift: the target is sheared by +b, the source by -b, so
    the best rigid fit turns ~2 deg from the truth, while DR's yaw is right (sigma 0.3 deg). Without the
    allowance that fit is dr_implausible; with it, it is published with a covariance that holds the truth
    (the common-shear refinement cannot explain the pair: its 22 % stretch, 12 m off, must not be published)."""
    rng = np.random.default_rng(3)
    b = np.radians(2.0)
    T_t = geo.make_T(geo.rot_z(0.2), [0.0, 0.0, -30.0])
    T_s = geo.make_T(geo.rot_z(0.2 + np.pi), [40.0, 15.0, -30.0])
    Pt, Ps = shear(cloud(ROUGH, rng, T_t), b), shear(cloud(ROUGH, rng, T_s), -b)
    t = Submap(0, 10**9, T_t, 0, 0, Pt.astype(np.float32), 0.0)
    s = Submap(1, 2 * 10**9, geo.make_T(np.eye(3), [6.0, -4.0, 0.0]) @ T_s, 0, 0, Ps.astype(np.float32), 3000.0)
    T_true = geo.inv(T_t) @ T_s
    C = np.diag([10.0 ** 2, 10.0 ** 2, 1.0, 1e-4, 1e-4, np.radians(0.3) ** 2])

    def run(**kw):
        cfg = DetectionConfig(verification=VerificationConfig(**kw))
        return PairVerifier(cfg).verify(s, t, None, 0, C, build_surface(Pt))
    off = run(dr_gate_distortion=False)
    assert off.status == "dr_implausible", off.status
    assert geo.pose_error(off.best.reg.T_target_source, T_true)[1] > 1.5  # the rigid fit's yaw error
    on = run()
    assert on.status == "closure", on.status
    err_m, err_deg = geo.pose_error(on.closure.T_target_source, T_true)
    assert err_m < 1.5 and err_deg < 2.5, (err_m, err_deg)
    delta = geo.se3_delta(on.closure.T_target_source, T_true)
    assert delta @ np.linalg.solve(on.closure.covariance, delta) < 12.6  # chi2(6) 95 %: the truth is inside
    assert np.degrees(np.sqrt(on.closure.covariance[5, 5])) > 1.0  # the allowance, not the 0.3 deg of a clean fit


def test_distortion_allowance_only_when_dr_alone_explains_no_hypothesis(monkeypatch):
    """Pure logic of _decide: the best fit among the hypotheses DR alone explains; only when there is none, the
    allowance's Mahalanobis^2 counts, and from then on for the rivals too (``_plausible``)."""
    from bathy_lc_ros.detection.registration import Registration
    from bathy_lc_ros.detection.verify import Hypothesis, Verdict
    from bathy_lc_ros.verification.fit import FitScore

    v = PairVerifier(DetectionConfig())
    seen = []
    monkeypatch.setattr(v, "_accept", lambda s, t, best, hyps, *a: seen.append(
        (best.origin, v._distorted, [h.origin for h in hyps if v._plausible(h)])) or Verdict("closure", None, best,
                                                                                            hyps, None))

    def h(origin, cost, d2, d2_dist):
        reg = Registration(np.eye(4), True, 1.0, 0.1, 100, 5, np.eye(6), np.eye(6))
        return Hypothesis(origin, np.eye(4), reg, FitScore(cost, 0.2, 0.9, 500, np.zeros(3)), d2, d2_dist)
    g = v.gate
    nominal, wide, out = h("dr", 0.06, g - 1, g - 2), h("ransac0", 0.04, g + 9, g - 5), h("ransac1", 0.01, 99, 98)
    v._decide(None, None, [nominal, wide, out], "ransac_failed", 0, None, None, None, None, None, None)
    assert seen[-1] == ("dr", False, ["dr"])  # the better-fitting one only the allowance explains is no rival
    v._decide(None, None, [wide, out], "ransac_failed", 0, None, None, None, None, None, None)
    assert seen[-1] == ("ransac0", True, ["ransac0"])
    assert v._decide(None, None, [out], "ransac_failed", 0, None, None, None, None, None, None).status \
        == "dr_implausible"
    off = PairVerifier(DetectionConfig(verification=VerificationConfig(dr_gate_distortion=False)))
    assert off._decide(None, None, [wide, out], "x", 0, None, None, None, None, None, None).status == "dr_implausible"


def test_a_rival_of_the_wider_search_counts_only_when_it_fits_no_worse_than_the_best():
    """Pure logic of _rival: rivals from a turned landscape or refined at the fine radius (many more GICP starts,
    more chance fits) count within searched_rival_cost_ratio (1.0) of the best pose's cost; a landscape minimum
    at the published yaw and the wide radius within ambiguity_cost_ratio (1.5)."""
    from types import SimpleNamespace

    from bathy_lc_ros.detection.registration import Registration
    from bathy_lc_ros.detection.verify import Hypothesis
    from bathy_lc_ros.verification.fit import FitScore

    cfg = DetectionConfig(verification=VerificationConfig(landscape_alternatives=0, fine_correspondence_distance_m=0.0,
                                                          ambiguity_min_z=0.0))
    v = PairVerifier(cfg)
    v._min_overlap = 100

    def h(origin, cost, x):
        T = geo.make_T(t=[x, 0.0, 0.0])
        reg = Registration(T, True, 1.0, 0.1, 100, 5, np.eye(6), np.eye(6))
        return Hypothesis(origin, T, reg, FitScore(cost, 0.2, 0.9, 500, np.zeros(3)), 1.0, 1.0)
    best = h("dr", 0.05, 0.0)
    info = SimpleNamespace(covariance=np.eye(6) * 0.01)

    def rival(*others):
        r, _ = v._rival(best, [best, *others], info, np.eye(4), np.eye(6) * 100.0, None, None, None, None)
        return None if r is None else r.origin
    for origin in ("landscape_turned0", "landscape1+fine", "landscape_turned2+fine"):
        assert rival(h(origin, 0.06, 10.0)) is None  # 1.2 x the best: a chance fit of the wider search
        assert rival(h(origin, 0.048, 10.0)) == origin  # fits better than the best pose: ambiguous
    assert rival(h("landscape0", 0.06, 10.0)) == "landscape0"
    assert rival(h("landscape0", 0.08, 10.0)) is None  # beyond ambiguity_cost_ratio
    assert rival(h("landscape1+fine", 0.048, 1.0)) is None  # not distinct from the best pose
    loose = PairVerifier(replace(cfg, verification=replace(cfg.verification, searched_rival_cost_ratio=1.5)))
    loose._min_overlap = 100
    r, _ = loose._rival(best, [best, h("landscape_turned0", 0.06, 10.0)], info, np.eye(4), np.eye(6) * 100.0,
                        None, None, None, None)
    assert r is not None


def test_on_a_noisy_flat_seabed_a_rival_that_fits_worse_beyond_chance_is_no_rival():
    """The flat family's seabed (decimetre micro-relief, simulated terrain) under 0.15 m MBES noise: every pose's
    fit cost is mostly noise, so a landscape minimum 10+ m away fits within 1.41 x the best cost, inside the 1.5
    ratio; over the points both overlap it fits worse by 7.5 standard errors (ambiguity_min_z: 5), so the true
    closure is published (and stays ambiguous on the ratio alone). The wide pose is the one published here
    (fine_final_cost_ratio 0); with the default coarse to fine the fine pose is, and it is correct too."""
    from bathy_lc_ros.config.sim import TerrainConfig
    from bathy_lc_ros.sim.terrain import generate_terrain
    from test_verification_registration import cloud
    ter = generate_terrain(TerrainConfig(families=("plain", "fractal"), weights=(1.0, 0.05), mean_depth_m=0.0,
                                         regional_slope_deg=0.0), (-150, 200, -150, 200), np.random.default_rng(7))
    rng = np.random.default_rng(4)
    T_t = geo.make_T(geo.rot_z(0.2), [0.0, 0.0, -30.0])
    T_s = geo.make_T(geo.rot_z(1.1), [40.0, 15.0, -30.0])
    Pt, Ps = cloud(ter.height, rng, T_t, noise=0.15), cloud(ter.height, rng, T_s, noise=0.15)
    a = rng.random() * 2 * np.pi
    E = geo.make_T(geo.rot_z(np.radians(0.3)), [5.0 * np.cos(a), 5.0 * np.sin(a), 0.0])
    t = Submap(0, 10**9, T_t, 0, 0, Pt.astype(np.float32), 0.0)
    s = Submap(1, 2 * 10**9, E @ T_s, 0, 0, Ps.astype(np.float32), 3000.0)
    T_true = geo.inv(T_t) @ T_s
    # with 50 GICP iterations the rival stays at its landscape minimum (with the default 150 it slides off it)
    wide = dict(fine_final_cost_ratio=0.0)
    ratio_only = verify(s, t, None, 8.0, gicp_iterations=50, ambiguity_min_z=0.0, **wide)
    assert ratio_only.status == "ambiguous" and ratio_only.rival is not None
    assert ratio_only.rival.fit.cost < 1.5 * ratio_only.best.fit.cost
    assert np.linalg.norm(ratio_only.rival.reg.T_target_source[:2, 3] - T_true[:2, 3]) > 10.0
    assert verify(s, t, None, 8.0, ambiguity_min_z=0.0, **wide).status == "closure"  # 150: no rival within it
    for v in (verify(s, t, None, 8.0, gicp_iterations=50, **wide), verify(s, t, None, 8.0)):
        assert v.status == "closure", v.status
        err_m, err_deg = geo.pose_error(v.closure.T_target_source, T_true)
        assert err_m < 2.0 and err_deg < 1.0  # the project's "correct": 2 m / 2 deg
        delta = geo.se3_delta(v.closure.T_target_source, T_true)
        assert delta @ np.linalg.solve(v.closure.covariance, delta) < 12.6  # chi2(6) 95 %: a covariance that says so


def test_where_gicp_goes_with_only_close_correspondences_is_a_rival(monkeypatch):
    """Pure logic of _rival's fine stage (fine_correspondence_distance_m): GICP again from the best pose with the
    short radius (scripted here to land 6 m away, fitting better) is a rival; one that stays within its basin is
    not; 0 turns the stage off. Landscape minima off, so nothing else is searched."""
    from bathy_lc_ros.detection.verify import Hypothesis
    s, t, _, T_true = pair(ROUGH, (2.0, -1.0))
    Ps, Pt = np.asarray(s.points, float), np.asarray(t.points, float)
    Pfit, surface = Ps[::2], build_surface(Pt)
    T_prior = geo.inv(t.T_odom_submap) @ s.T_odom_submap
    C = np.diag([100.0, 100.0, 1.0, 1e-4, 1e-4, np.radians(1.0) ** 2])

    def run(fine_m, offset_m):
        pv = PairVerifier(DetectionConfig(verification=VerificationConfig(
            landscape_alternatives=0, fine_correspondence_distance_m=fine_m)))
        pv._min_overlap, pv._distorted = 400, False
        best = pv._refine("dr", T_true, Ps, Pt, Pfit, surface, T_prior, C)
        info = pv.information(surface, Pfit, best.reg.T_target_source)
        real, radii = pv._refine, []

        def scripted(origin, T0, *a):
            radii.append(a[-1])
            h = real(origin, T0, *a)  # GICP lands back at the best pose; moved by offset_m, fitting better
            reg = h.reg._replace(T_target_source=geo.make_T(t=[0.0, offset_m, 0.0]) @ h.reg.T_target_source)
            return h._replace(reg=reg, fit=h.fit._replace(cost=0.5 * best.fit.cost))
        monkeypatch.setattr(pv, "_refine", scripted)
        hyps = [best]
        rival, _ = pv._rival(best, hyps, info, T_prior, C, Ps, Pt, Pfit, surface)
        return rival, radii, hyps

    rival, radii, hyps = run(2.0, 6.0)
    assert radii == [2.0] and isinstance(rival, Hypothesis) and rival.origin == "fine" and hyps[-1] is rival
    assert run(2.0, 0.0)[0] is None  # it stayed: no distinct alternative
    rival, radii, _ = run(0.0, 6.0)
    assert rival is None and radii == []


def test_coarse_to_fine_publishes_the_fine_pose_where_the_wide_radius_slid_along_sand_wave_crests():
    """Two 100 m discs 170 m apart over sand waves whose crests run along the separation (as in
    test_detection_registration): GICP at the wide 5 m radius from the true pose slides > 3 m towards more overlap;
    ``_finer`` refines it again at fine_correspondence_distance_m (2 m) and takes that pose, back within 1 m of the
    truth, keeping the wide one as a hypothesis; fine_final_cost_ratio 0 keeps the wide pose."""
    from test_verification_registration import cloud
    waves = lambda x, y: (1.5 * np.sin(2 * np.pi * (x + 4.0 * np.sin(2 * np.pi * y / 90.0)) / 25.0)  # noqa: E731
                          + 0.15 * np.sin(x / 2.1 + y / 3.3))
    rng = np.random.default_rng(0)
    T_t, T_s = geo.make_T(t=[0.0, 0.0, -30.0]), geo.make_T(geo.rot_z(0.4), [0.0, 170.0, -30.0])
    Pt, Ps = cloud(waves, rng, T_t), cloud(waves, rng, T_s)
    T_true = geo.inv(T_t) @ T_s
    Pfit, surface = Ps[::2], build_surface(Pt)
    C = np.diag([100.0, 100.0, 1.0, 1e-4, 1e-4, np.radians(2.0) ** 2])
    for ratio in (1.1, 0.0):
        pv = PairVerifier(DetectionConfig(verification=VerificationConfig(fine_final_cost_ratio=ratio)))
        pv._pair, pv._pair_points, pv._min_overlap, pv._distorted = None, None, 100, False
        wide = pv._refine("dr", T_true, Ps, Pt, Pfit, surface, T_true, C)
        assert geo.pose_error(wide.reg.T_target_source, T_true)[0] > 3.0
        hyps = [wide]
        best = pv._finer(wide, hyps, Ps, Pt, Pfit, surface, T_true, C)
        if ratio == 0.0:
            assert best is wide and hyps == [wide]
            continue
        assert best.origin == "dr+fine" and hyps == [wide, best]
        assert geo.pose_error(best.reg.T_target_source, T_true)[0] < 1.0
        assert best.fit.cost <= ratio * wide.fit.cost
        assert pv._finer(best, hyps, Ps, Pt, Pfit, surface, T_true, C) is best  # a fine pose is not refined again


def test_the_fine_stage_replaces_the_best_only_when_it_fits_about_as_well_converged_and_inside_the_dr_gate(
        monkeypatch):
    """Pure logic of ``_finer`` (scripted GICP): adopted when converged, DR-plausible, overlapping enough and within
    fine_final_cost_ratio of the wide pose's cost; otherwise the wide pose stays the best. A '+fine' best gets no
    second fine stage in the ambiguity test either."""
    s, t, _, T_true = pair(ROUGH, (2.0, -1.0))
    Ps, Pt = np.asarray(s.points, float), np.asarray(t.points, float)
    Pfit, surface = Ps[::2], build_surface(Pt)
    T_prior = geo.inv(t.T_odom_submap) @ s.T_odom_submap
    C = np.diag([100.0, 100.0, 1.0, 1e-4, 1e-4, np.radians(1.0) ** 2])
    pv = PairVerifier(DetectionConfig(verification=VerificationConfig(landscape_alternatives=0,
                                                                      fine_final_cost_ratio=1.1)))
    pv._pair, pv._pair_points, pv._min_overlap, pv._distorted = None, None, 400, False
    wide = pv._refine("ransac0", T_true, Ps, Pt, Pfit, surface, T_prior, C)
    real = pv._refine

    def with_fine(cost_ratio=1.05, converged=True, d2=0.0, overlap=None):
        def scripted(origin, T0, *a):
            assert a[-1] == 2.0 and origin == "ransac0+fine"
            h = real(origin, T0, *a)
            fit = h.fit._replace(cost=cost_ratio * wide.fit.cost, overlap=overlap or h.fit.overlap)
            return h._replace(reg=h.reg._replace(converged=converged), fit=fit, dr_d2=d2)
        monkeypatch.setattr(pv, "_refine", scripted)
        pv._fine_tried = (None, None)  # a new script: not the fine stage computed for the last one
        return pv._finer(wide, [wide], Ps, Pt, Pfit, surface, T_prior, C)

    assert with_fine().origin == "ransac0+fine"
    assert with_fine(cost_ratio=0.5).origin == "ransac0+fine"
    assert with_fine(cost_ratio=1.2) is wide
    assert with_fine(converged=False) is wide
    assert with_fine(d2=pv.gate + 1.0) is wide
    assert with_fine(overlap=399) is wide
    fine = with_fine()
    info = pv.information(surface, Pfit, fine.reg.T_target_source)
    calls = []
    monkeypatch.setattr(pv, "_refine", lambda *a: calls.append(a) or real(*a))
    pv._rival(fine, [wide, fine], info, T_prior, C, Ps, Pt, Pfit, surface)
    assert calls == []  # no fine stage of the fine pose


def distort(P, shear_rad, stretch):
    """Submap points (N, 3) as DR builds them under a course bias ``shear_rad`` and a DVL scale error ``stretch``:
    (x, y) -> (x (1 + k), y + b x (1 + k)), x forward (the inverse of verification/refine.py's undistort)."""
    P = np.array(P, dtype=float, copy=True)
    P[:, 0] *= 1.0 + stretch
    P[:, 1] += shear_rad * P[:, 0]
    return P


def test_distortion_refinement_only_where_the_distortion_stands_out():
    """A 2 deg course bias and a 2 % DVL scale error distort both submaps of a crossing pair: the refinement (and
    GICP between the undistorted submaps) publishes a pose nearer the truth than the rigid fit, with its
    (shear, stretch) for the back-end. The same pair undistorted: its (shear, stretch) do not stand out of their
    noise, and the rigid fit is published as it is (with distortion_min_mahalanobis2 0 it was moved), with its
    measurement of about no distortion for the back-end."""
    s, t, m, T_true = pair(ROUGH, (8.0, -5.0))
    b, k = np.radians(2.0), 0.02
    s_d = replace(s, points=distort(s.points, b, k).astype(np.float32))
    t_d = replace(t, points=distort(t.points, b, k).astype(np.float32))
    gated = dict(distortion_min_mahalanobis2=4.0, distortion_polish=True)
    v = verify(s_d, t_d, m, 15.0, **gated)
    assert v.status == "closure", v.status
    rigid = geo.pose_error(v.best.reg.T_target_source, T_true)
    published = geo.pose_error(v.closure.T_target_source, T_true)
    assert rigid[0] > 1.0 and published[0] < 0.2 and published[1] < 0.2, (rigid, published)
    assert v.closure.distortion is not None and abs(np.degrees(v.closure.distortion[0]) - 2.0) < 0.5

    clean = verify(s, t, m, 15.0, **gated)
    assert clean.status == "closure"
    np.testing.assert_array_equal(clean.closure.T_target_source, clean.best.reg.T_target_source)
    # its measurement still goes to the back-end (a course bias of about none), within its noise
    d, C = clean.closure.distortion, clean.closure.distortion_covariance
    assert d is not None and float(d @ np.linalg.solve(C, d)) <= 4.0 and abs(np.degrees(d[0])) < 0.5, (d, C)
    always = verify(s, t, m, 15.0, distortion_min_mahalanobis2=0.0, distortion_polish=False)
    assert not np.allclose(always.closure.T_target_source, always.best.reg.T_target_source)
    # the same distorted pair counted as a weak closure (its sigma above weak_closure_sigma_m): the seabed that
    # cannot pin the pose cannot pin a shear and a stretch either, so the rigid pose is published; its measured
    # distortion still goes to the back-end
    weak = verify(s_d, t_d, m, 15.0, weak_closure_sigma_m=0.01, weak_landscape_ratio=0.0, **gated)
    assert weak.status == "closure", weak.status
    np.testing.assert_array_equal(weak.closure.T_target_source, weak.best.reg.T_target_source)
    assert weak.closure.distortion is not None and abs(np.degrees(weak.closure.distortion[0]) - 2.0) < 0.5


def test_distortion_stands_out_only_beyond_its_noise():
    """Pure logic: (shear, stretch) stand out when their Mahalanobis^2 exceeds the threshold; an unobserved
    measurement (no covariance) never does, unless the threshold is 0 (always)."""
    from bathy_lc_ros.detection.verify import _stands_out
    cov = np.diag([0.01 ** 2, 0.005 ** 2])
    assert _stands_out(np.array([0.03, 0.0]), cov, 4.0)  # 3 sigma: 9 > 4
    assert not _stands_out(np.array([0.01, 0.005]), cov, 4.0)  # 1 + 1 = 2
    assert not _stands_out(np.array([1.0, 1.0]), None, 4.0)
    assert _stands_out(np.array([0.0, 0.0]), None, 0.0)


def _egg_loop(chain_prior: bool):
    """Periodic seabed (EGG, 25 m), the detector's own DR model 3 % of distance: over the 3000 m loop DR is
    uncertain by ~50 m, so GICP's pose has rivals one wavelength away. Submap 1 (just before the source, 10 m of
    travel) closed onto the target already (its true pose, as if verified): chained through it, the source's prior
    is uncertain by ~3 m. → (the source's verdict statuses, its closures, the detector, the true T_target_source)."""
    from bathy_lc_ros.config.drift import DriftConfig
    from bathy_lc_ros.detection.detector import LoopClosureDetector
    from bathy_lc_ros.config.detection import CandidateConfig, MatchingConfig

    rng = np.random.default_rng(4)
    T_t = geo.make_T(geo.rot_z(0.2), [0.0, 0.0, -30.0])
    T_b, T_s = (geo.make_T(geo.rot_z(1.1), [x, y, -30.0]) for x, y in ((36.0, 11.0), (40.0, 15.0)))
    E = geo.make_T(geo.rot_z(np.radians(0.5)), [9.0, -6.0, 0.0])  # DR's error, alike for b and s
    t = Submap(0, 10**9, T_t, 0, 0, cloud(EGG, rng, T_t).astype(np.float32), 0.0)
    b = Submap(1, 2 * 10**9, E @ T_b, 0, 0, cloud(EGG, rng, T_b).astype(np.float32), 2990.0)
    s = Submap(2, 3 * 10**9, E @ T_s, 0, 0, cloud(EGG, rng, T_s).astype(np.float32), 3000.0)
    cfg = DetectionConfig(matching=MatchingConfig(mode="none"), candidates=CandidateConfig(exclude_last_k=1),
                          verification=VerificationConfig(chain_prior=chain_prior, chain_min_checks=0))
    det = LoopClosureDetector(cfg, None, drift=DriftConfig(horizontal_fraction=0.03))
    assert det.add_submap(t) == []
    det.add_submap(b)  # its own closure is as ambiguous as the source's; given as verified:
    if chain_prior:
        det.chain.add(0, 1, geo.inv(T_t) @ T_b, np.diag([0.3, 0.3, 0.1, 1e-3, 1e-3, 2e-3]) ** 2, 0.0, 2990.0)
    closures = det.add_submap(s)
    return [v.status for v in det.last_verdicts], closures, det, geo.inv(T_t) @ T_s


def test_a_periodic_pair_ambiguous_under_dr_closes_under_the_prior_chained_through_a_neighbour_s_closure():
    statuses, closures, det, _ = _egg_loop(chain_prior=False)
    assert statuses == ["ambiguous"] and closures == [] and det.chain is None
    statuses, closures, det, T_true = _egg_loop(chain_prior=True)
    assert statuses == ["closure"] and len(closures) == 1, statuses
    assert det.stats.chain_registrations == 1 and det.stats.chain_closures == 1
    err_m, err_deg = geo.pose_error(closures[0].T_target_source, T_true)
    assert err_m < 0.5 and err_deg < 0.5
    assert len(det.chain) == 1  # a chained closure is never chained through in turn


def test_a_second_look_under_a_chained_prior_must_overlap_as_much_as_a_searched_closure():
    s, t, m, T_true = pair(ROUGH, (8.0, -5.0))
    surf = build_surface(np.asarray(t.points, float))
    C = np.diag([2.0 ** 2, 2.0 ** 2, 1.0, 1e-4, 1e-4, np.radians(0.5) ** 2])
    for need, status in ((0.0, "closure"), (0.99, "too_few_overlap_cells")):  # 0.99: more than this pair overlaps
        verifier = PairVerifier(DetectionConfig(verification=VerificationConfig(correlation_min_fit_overlap=need)))
        v_dr = verifier.verify(s, t, m, m.num_matches, C * 50.0, surf)
        assert v_dr.status == "closure"  # under DR's own prior a GICP pose needs min_overlap_fraction only
        v = verifier.verify(s, t, m, m.num_matches, C, surf, T_prior=T_true, prior_origin="chain")
        assert v.status == status, (need, v.status)
    assert geo.pose_error(v_dr.closure.T_target_source, T_true)[0] < 0.3
