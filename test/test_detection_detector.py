"""Candidate index (vs brute force, flat cost) and the end-to-end detector with a fake embedding."""
import dataclasses
import time

import numpy as np
import pytest
from test_detection_registration import disc_points, seabed

from bathy_lc_ros.config.detection import CandidateConfig, DetectionConfig
from bathy_lc_ros.detection.candidates import CentreIndex, brute_force_query
from bathy_lc_ros.detection.detector import CandidateOutcome, LoopClosureDetector
from bathy_lc_ros.geometry import inv, make_T, pose_error, rot_z, rpy_to_R, transform_points
from bathy_lc_ros.types import LoopClosure, Submap, SubmapFeatures

# ---------------------------------------------------------------- candidate index


def survey_centres(n: int, rng) -> np.ndarray:
    """Lawnmower-like submap centres at constant density (50 m along track, 200 m line spacing)."""
    per_line = max(int(np.sqrt(n * 4)), 1)
    k = np.arange(n)
    xy = np.c_[(k % per_line) * 50.0, (k // per_line) * 200.0]
    return xy + rng.normal(0, 5.0, xy.shape)


def test_index_matches_brute_force():
    rng = np.random.default_rng(0)
    xy = survey_centres(2000, rng)
    idx = CentreIndex(100.0)
    for i, c in enumerate(xy):
        idx.add(i, c)
    assert len(idx) == 2000 and 5 in idx
    for _ in range(50):
        q, r = rng.uniform(xy.min(0) - 200, xy.max(0) + 200), rng.uniform(0, 400)
        exclude = set(rng.choice(2000, 100).tolist())
        assert idx.query(q, r, exclude) == brute_force_query(range(2000), xy, q, r, exclude)
    assert idx.query(xy[0], 1e7) == list(range(2000))  # huge radius: the occupied-cell scan path
    with pytest.raises(ValueError):
        idx.add(3, (0.0, 0.0))
    with pytest.raises(ValueError):
        idx.query((np.nan, 0.0), 10.0)


def test_index_query_cost_is_flat():
    rng = np.random.default_rng(1)

    def per_query(n):
        xy = survey_centres(n, rng)
        idx = CentreIndex(100.0)
        for i, c in enumerate(xy):
            idx.add(i, c)
        qs = xy[rng.choice(n, 200)]
        t0 = time.perf_counter()
        hits = sum(len(idx.query(q, 300.0)) for q in qs)
        return (time.perf_counter() - t0) / len(qs), hits / len(qs)

    per_query(500)  # warm-up
    t1k, h1k = min(per_query(1000) for _ in range(3))
    t10k, h10k = min(per_query(10000) for _ in range(3))
    assert t10k < 3.0 * t1k, (t1k, t10k)
    assert 0.5 < h10k / h1k < 2.0  # same local density: same work per query


# ---------------------------------------------------------------- fake mission + embedding

LATTICE_M, W = 8.0, 32


def lattice_code(ij: np.ndarray, salt: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) int world-lattice cells → deterministic unit descriptors (K, W) and weights (K,) per place."""
    desc, w = np.empty((len(ij), W)), np.empty(len(ij))
    for k, (i, j) in enumerate(ij):
        r = np.random.default_rng([int(i) & 0xFFFF, int(j) & 0xFFFF, salt])
        v = r.normal(size=W)
        desc[k], w[k] = v / np.linalg.norm(v), r.uniform()
    return desc, w


class World:
    """Synthetic seabed + true submap poses; ``embed`` peeks at the truth to emit place-derived descriptors."""

    def __init__(self, seed=0):
        self.f = seabed(seed)
        self.rng = np.random.default_rng(seed + 7)
        self.T_world = {}
        self.embed_calls = []

    def submap(self, sid, centre_xy, yaw, travelled, T_drift=np.eye(4), n=8192):
        T_w = make_T(rpy_to_R(0.01, -0.01, yaw), [centre_xy[0], centre_xy[1], -20.0])
        self.T_world[sid] = T_w
        P = transform_points(inv(T_w), disc_points(self.f, centre_xy, self.rng, n))
        return Submap(id=sid, stamp_ns=sid * 10**9, T_odom_submap=T_drift @ T_w, first_ping_stamp_ns=sid * 10**9,
                      last_ping_stamp_ns=sid * 10**9 + 1, points=P.astype(np.float32), travelled_m=travelled)

    def embed(self, s: Submap) -> SubmapFeatures:
        self.embed_calls.append(s.id)
        T_w = self.T_world[s.id]
        c = T_w[:2, 3]
        r = int(73 / LATTICE_M) + 1
        ij = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)
        ij = ij + np.floor(c / LATTICE_M).astype(int)
        xy = ij * LATTICE_M
        ij = ij[np.hypot(*(xy - c).T) < 73.0]
        xy = ij * LATTICE_M + self.rng.normal(0, 0.3, (len(ij), 2))  # keypoint position jitter
        kp = transform_points(inv(T_w), np.c_[xy, self.f(xy[:, 0], xy[:, 1])])
        desc, w = lattice_code(ij)
        desc = desc + self.rng.normal(0, 0.004, desc.shape)
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        # a few distractors with random descriptors
        kd = self.rng.normal(size=(20, W))
        kp = np.r_[kp, transform_points(inv(T_w), np.c_[c + self.rng.uniform(-50, 50, (20, 2)), np.full(20, -60.0)])]
        return SubmapFeatures(kp.astype(np.float32), np.r_[w, self.rng.uniform(size=20)].astype(np.float32),
                              np.r_[desc, kd / np.linalg.norm(kd, axis=1, keepdims=True)].astype(np.float32))


def drift(dx, dy, dyaw_deg, about_xy):
    """A DR error: yaw about a point plus a translation (odom ← world)."""
    p = make_T(t=[about_xy[0], about_xy[1], 0.0])
    return make_T(t=[dx, dy, 0.0]) @ p @ make_T(rot_z(np.radians(dyaw_deg))) @ inv(p)


def run_mission(cfg=None, seed=0, drift_about=(40.0, 10.0)):
    """target 0 at the origin, 11 fillers far away, then a DR-drifted revisit (12) and a false revisit (13):
    DR puts 13 near the origin but it truly lies 600 m away. The revisit's DR error is 3.6 m + 1.5 deg yaw
    about ``drift_about`` (its own centre by default; far away → a large translation error too)."""
    world = World(seed)
    det = LoopClosureDetector(cfg or DetectionConfig(), world.embed)
    out = {}
    out[0] = det.add_submap(world.submap(0, (0.0, 0.0), 0.3, 0.0))
    for k in range(1, 12):
        out[k] = det.add_submap(world.submap(k, (400.0 + 60 * k, 0.0), 0.0, 200.0 * k))
    D = drift(3.0, -2.0, 1.5, drift_about)
    out[12] = det.add_submap(world.submap(12, (40.0, 10.0), 1.2, 2600.0, T_drift=D))
    D13 = make_T(t=[-580.0, -590.0, 0.0])
    out[13] = det.add_submap(world.submap(13, (600.0, 600.0), 2.0, 2800.0, T_drift=D13))
    return world, det, out


@pytest.fixture(scope="module", params=[(40.0, 10.0), (1000.0, 0.0)], ids=["drift_4m", "drift_27m"])
def mission(request):
    return run_mission(drift_about=request.param)


def test_detector_recovers_revisit(mission):
    world, det, out = mission
    assert all(out[k] == [] for k in range(12))
    (lc,) = out[12]
    assert (lc.source_id, lc.target_id) == (12, 0)
    T_true = inv(world.T_world[0]) @ world.T_world[12]
    T_prior = inv(det.submap(0).T_odom_submap) @ det.submap(12).T_odom_submap
    assert pose_error(T_prior, T_true)[0] > 3.0  # the DR error is real...
    dt, dr = pose_error(lc.T_target_source, T_true)
    assert dt < 1.0 and dr < 1.0, (dt, dr)  # ...and registration removes it
    dtc, drc = pose_error(lc.T_target_source_coarse, T_true)
    assert dtc < 3.0 and drc < 3.0
    assert lc.num_matches >= 3 and lc.consistency_rms_after < lc.consistency_rms_before
    assert lc.source_stamp_ns == 12 * 10**9 and lc.target_stamp_ns == 0
    C = lc.covariance
    assert C.shape == (6, 6) and np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)


def test_false_revisit_yields_no_closure(mission):
    world, det, out = mission
    assert out[13] == []
    assert [o.target_id for o in det.last_outcomes] == [0]  # it was a candidate (DR overlap) with no descriptor
    (o,) = det.last_outcomes  # support; GICP from DR alone (the fallback) found nothing the verification accepts
    assert o.num_matches < det.config.matching.min_matches and o.status != "closure"


def test_dr_fallback_finds_what_the_descriptors_miss():
    """Descriptors that do not separate (low-relief seabed): the revisit still closes by GICP from DR alone,
    through the same verification; with the fallback off it is lost. The false revisit stays rejected."""
    def blind_embed(world):
        def embed(s):
            f = world.embed(s)
            if s.id in (12, 13):  # the revisits' descriptors match nothing
                r = np.random.default_rng(s.id).normal(size=f.descriptors.shape)
                f = f._replace(descriptors=(r / np.linalg.norm(r, axis=1, keepdims=True)).astype(np.float32))
            return f
        return embed

    results = {}
    for n in (0, 1):
        cfg = DetectionConfig()
        cfg = dataclasses.replace(cfg, matching=dataclasses.replace(cfg.matching, dr_fallback_registrations=n))
        world = World(0)
        det = LoopClosureDetector(cfg, blind_embed(world))
        det.add_submap(world.submap(0, (0.0, 0.0), 0.3, 0.0))
        for k in range(1, 12):
            det.add_submap(world.submap(k, (400.0 + 60 * k, 0.0), 0.0, 200.0 * k))
        out12 = det.add_submap(world.submap(12, (40.0, 10.0), 1.2, 2600.0, T_drift=drift(3.0, -2.0, 1.5, (40.0, 10.0))))
        out13 = det.add_submap(world.submap(13, (600.0, 600.0), 2.0, 2800.0, T_drift=make_T(t=[-580.0, -590.0, 0.0])))
        results[n] = (world, det, out12, out13)
    _, det0, out12, out13 = results[0]
    assert out12 == [] and out13 == [] and det0.stats.dr_fallback_registrations == 0
    assert det0.stats.rejected["too_few_matches"] == 2
    world, det1, out12, out13 = results[1]
    (lc,) = out12
    assert (lc.source_id, lc.target_id) == (12, 0) and lc.num_matches < det1.config.matching.min_matches
    dt, dr = pose_error(lc.T_target_source, inv(world.T_world[0]) @ world.T_world[12])
    assert dt < 1.0 and dr < 1.0, (dt, dr)
    assert out13 == [] and det1.stats.dr_fallback_registrations == 2


def test_embed_once_and_stats(mission):
    world, det, _ = mission
    assert sorted(world.embed_calls) == list(range(14))  # each submap embedded exactly once
    st = det.stats
    assert st.submaps_added == 14 and st.closures == 1
    assert st.candidates_tested == 2 and st.candidates_accepted == 1
    assert st.rejected["too_few_matches"] == 0 and st.dr_fallback_registrations == 1  # the false revisit
    assert all(v >= 0 for v in st.time_s.values()) and st.time_s["gicp"] > 0


def test_temporal_exclusion_and_determinism():
    world = World(3)
    base = DetectionConfig()
    det = LoopClosureDetector(base, world.embed)
    det.add_submap(world.submap(0, (0.0, 0.0), 0.0, 0.0))
    # close in travel (< exclude_travel_m) and among the last K: never a candidate
    s1 = world.submap(1, (30.0, 0.0), 0.0, 100.0)
    assert det.candidates(s1) == []
    cfg = dataclasses.replace(base, candidates=CandidateConfig(exclude_last_k=0, exclude_travel_m=0.0))
    det2 = LoopClosureDetector(cfg, world.embed)
    det2.add_submap(det.submap(0))  # features cached: not re-embedded
    assert world.embed_calls == [0]
    assert det2.candidates(s1) == [0]
    a = det2.add_submap(s1)
    det3 = LoopClosureDetector(cfg, world.embed)
    det3.add_submap(det.submap(0))
    b = det3.add_submap(s1)
    assert len(a) == len(b) == 1 and np.array_equal(a[0].T_target_source, b[0].T_target_source)
    with pytest.raises(ValueError):
        det3.add_submap(s1)  # same id twice


def test_submap_validation():
    world = World(4)
    det = LoopClosureDetector(DetectionConfig(), world.embed)
    s = world.submap(0, (0.0, 0.0), 0.0, 0.0, n=100)
    s.points[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        det.add_submap(s)
    s = world.submap(1, (0.0, 0.0), 0.0, 0.0, n=100)
    s.T_odom_submap = s.T_odom_submap * 2.0
    with pytest.raises(ValueError, match="rigid"):
        det.add_submap(s)


def test_fallback_tries_the_untried_candidates_nearest_dr_first():
    """Pure ranking logic (registration stubbed): after the max_registrations best-matched candidates fail, the
    fallback registers the candidates not tried yet by DR distance, the accepted ones with their matches; the
    rest are rejected not_best / too_few_matches."""
    def run(winner, fallback):
        cfg = DetectionConfig()
        cfg = dataclasses.replace(cfg, matching=dataclasses.replace(cfg.matching, max_registrations=3,
                                                                    dr_fallback_registrations=fallback,
                                                                    retarget_min_gain_m=0.0))
        det = LoopClosureDetector(cfg, None)
        calls = []

        def register(s, t, m, n, out, score=float("nan"), **kw):
            calls.append((t.id, m))
            if t.id == winner:
                out.append(t.id)
        det._register = register
        # target DR distances from the source at the origin: 4 nearest (10 m), then 5 (20 m), 3, 2, 1
        targets = {k: Submap(k, k, make_T(t=[d, 0.0, 0.0]), 0, 0, np.zeros((1, 3), np.float32), 0.0)
                   for k, d in ((1, 90.0), (2, 70.0), (3, 50.0), (4, 10.0), (5, 20.0))}
        src = Submap(9, 9, np.eye(4), 0, 0, np.zeros((1, 3), np.float32), 0.0)
        accepted = [(30, 1, "m1"), (25, 2, "m2"), (20, 3, "m3"), (15, 4, "m4")]
        out = []
        det._register_ranked(src, targets, accepted, [(5, 5)], out)
        return calls, out, {o.target_id: o.status for o in det.last_outcomes}, det.stats.dr_fallback_registrations

    calls, out, status, fb = run(winner=4, fallback=2)
    assert calls == [(1, "m1"), (2, "m2"), (3, "m3"), (4, "m4")] and out == [4] and fb == 1
    assert status == {5: "too_few_matches"}  # found on the first fallback try: the second is not spent
    calls, out, status, fb = run(winner=5, fallback=2)
    assert calls[3:] == [(4, "m4"), (5, None)] and out == [5] and fb == 2  # few matches: GICP from DR alone
    calls, out, status, fb = run(winner=5, fallback=1)
    assert calls[3:] == [(4, "m4")] and out == [] and status == {5: "too_few_matches"}
    calls, out, status, fb = run(winner=4, fallback=0)
    assert len(calls) == 3 and out == [] and status == {4: "not_best", 5: "too_few_matches"} and fb == 0


def test_a_weak_first_closure_keeps_looking_and_the_strongest_stays():
    """Pure ranking logic (registration stubbed): the best-matched candidate verifies with a weak covariance
    (sigma 2.2 m > weak_closure_sigma_m), so the next ones are registered too and the strongest is kept, the
    weak one becoming not_best; a strong first closure ends the search; prefer_strong off: the first one stays."""
    from types import SimpleNamespace

    def run(sigmas, prefer=True):
        cfg = DetectionConfig()
        cfg = dataclasses.replace(cfg, matching=dataclasses.replace(cfg.matching, prefer_strong=prefer,
                                                                    retarget_min_gain_m=0.0))
        det = LoopClosureDetector(cfg, None)
        calls = []

        def register(s, t, m, n, out, score=float("nan"), **kw):
            calls.append(t.id)
            if sigmas.get(t.id) is not None:
                out.append(SimpleNamespace(target_id=t.id, covariance=np.diag([sigmas[t.id] ** 2] * 6)))
                det.stats.closures += 1
                det.last_outcomes.append(CandidateOutcome(t.id, n, "closure"))
        det._register = register
        targets = {k: Submap(k, k, make_T(t=[10.0 * k, 0.0, 0.0]), 0, 0, np.zeros((1, 3), np.float32), 0.0)
                   for k in (1, 2, 3, 4)}
        src = Submap(9, 9, np.eye(4), 0, 0, np.zeros((1, 3), np.float32), 0.0)
        out = []
        det._register_ranked(src, targets, [(30, 1, "m"), (29, 2, "m"), (28, 3, "m"), (27, 4, "m")], [], out)
        return calls, [c.target_id for c in out], {o.target_id: o.status for o in det.last_outcomes}, det.stats

    calls, kept, status, st = run({1: 2.2, 2: 1.3, 3: 1.0})
    assert calls == [1, 2] and kept == [2] and status == {1: "not_best", 2: "closure", 4: "not_best", 3: "not_best"}
    assert st.closures == 1 and st.rejected["not_best"] == 3
    calls, kept, status, _ = run({1: 2.2, 2: None, 3: 1.8})  # all weak: max_registrations tried, the stronger stays
    assert calls == [1, 2, 3] and kept == [3] and status[1] == "not_best" and status[4] == "not_best"
    calls, kept, _, _ = run({1: 1.2, 2: 0.5})  # strong first: done
    assert calls == [1] and kept == [1]
    calls, kept, _, _ = run({1: 2.2, 2: 1.3}, prefer=False)
    assert calls == [1] and kept == [1]


def test_a_closure_retargets_to_the_neighbour_it_predicts_overlaps_more():
    """Pure ranking logic (registration stubbed): targets 1-4 of an earlier line, 50 m apart in DR (and in travel),
    DR 30 m off at the revisit. The best-matched target 1 verifies and puts the source 45 m along the line from
    its centre: chained through the DR from 1 to 2, the source lies 5 m from 2's centre, so 2 is registered from
    that pose too and the smaller sigma stays. No retarget when the gain is below retarget_min_gain_m or the
    neighbour is too far in travel; a neighbour that verifies weaker is the one not kept."""
    from types import SimpleNamespace

    def run(sigmas, along=45.0, gain=15.0, max_travel=400.0):
        cfg = DetectionConfig()
        cfg = dataclasses.replace(cfg, matching=dataclasses.replace(
            cfg.matching, retarget_min_gain_m=gain, retarget_max_travel_m=max_travel))
        det = LoopClosureDetector(cfg, None)
        calls = []

        def register(s, t, m, n, out, score=float("nan"), extra_inits=(), **kw):
            calls.append((t.id, [(o, T.copy()) for o, T in extra_inits]))
            if sigmas.get(t.id) is not None:
                T = make_T(t=[along, 3.0, 0.0]) if t.id == 1 else make_T(t=[along - 50.0 * (t.id - 1), 3.0, 0.0])
                out.append(SimpleNamespace(target_id=t.id, covariance=np.diag([sigmas[t.id] ** 2] * 6),
                                           T_target_source=T))
                det.stats.closures += 1
                det.last_outcomes.append(CandidateOutcome(t.id, n, "closure"))
        det._register = register
        targets = {k: Submap(k, k, make_T(t=[30.0 + 50.0 * (k - 1), 0.0, 0.0]), 0, 0, np.zeros((1, 3), np.float32),
                             50.0 * (k - 1)) for k in (1, 2, 3, 4)}
        src = Submap(9, 9, make_T(t=[45.0, 3.0, 0.0]), 0, 0, np.zeros((1, 3), np.float32), 5000.0)
        out = []
        det._register_ranked(src, targets, [(30, 1, "m"), (12, 4, "m")], [(5, 2), (4, 3)], out)
        return calls, [c.target_id for c in out], {o.target_id: o.status for o in det.last_outcomes}, det.stats

    calls, kept, status, st = run({1: 1.0, 2: 0.6})
    assert [c[0] for c in calls] == [1, 2] and kept == [2] and st.retarget_registrations == 1
    (origin, T_chained), = calls[1][1]
    assert origin == "chained" and np.allclose(T_chained, make_T(t=[-5.0, 3.0, 0.0]))  # 1's pose, through DR 1 -> 2
    assert status == {1: "not_best", 2: "closure", 3: "too_few_matches", 4: "not_best"} and st.closures == 1
    calls, kept, status, st = run({1: 1.0, 2: 1.4})  # the neighbour verifies weaker: the first stays
    assert [c[0] for c in calls] == [1, 2] and kept == [1] and status[2] == "not_best" and st.closures == 1
    calls, kept, status, _ = run({1: 1.0, 2: None})  # the neighbour fails: the first stays; 2's reason is its own
    assert kept == [1] and status[1] == "closure" and 2 not in status  # (the stub records none)
    calls, kept, _, st = run({1: 1.0, 2: 0.6}, along=20.0)  # 20 m from 1, 30 m from 2: no gain
    assert [c[0] for c in calls] == [1] and kept == [1] and st.retarget_registrations == 0
    calls, kept, _, _ = run({1: 1.0, 2: 0.6}, max_travel=40.0)  # 2 is 50 m of travel from 1: DR between them unsure
    assert [c[0] for c in calls] == [1] and kept == [1]
    calls, kept, _, _ = run({1: 1.0, 2: 0.6}, gain=0.0)  # off
    assert [c[0] for c in calls] == [1] and kept == [1]


def test_the_chained_prior_narrows_dr_s_gate_and_anchors_only_what_dr_explains_rigidly():
    """Pure gating logic (verification stubbed): DR between target 1 (0 m of travel) and the source (1000 m) is
    unsure by ~10 m. A closure verified under DR's prior becomes a chain anchor only inside DR's rigid gate; one the
    chained prior verified is kept only inside DR's gate too (a pose DR cannot explain: the anchor was wrong)."""
    from bathy_lc_ros.detection.verify import Verdict
    from bathy_lc_ros.verification.chain import ChainedPrior

    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-50, 50, (200, 2)), rng.normal(0, 0.1, 200)].astype(np.float32)

    def run(dr_off_m, chained):
        det = LoopClosureDetector(DetectionConfig(), None)
        t = Submap(1, 1, np.eye(4), 0, 0, pts, 0.0)
        s = Submap(2, 2, make_T(t=[30.0, 0.0, 0.0]), 0, 0, pts, 1000.0)
        for sm in (t, s):
            det.track.add(sm.id, sm.T_odom_submap, sm.travelled_m)
        T = make_T(t=[30.0 + dr_off_m, 0.0, 0.0])  # the verified pose, dr_off_m from DR's
        lc = LoopClosure(2, 1, 2, 1, T, np.eye(6) * 0.01, 20, 1.0, 0.5)
        calls = []

        def verify(s_, t_, m, n, C, surface, extra_inits=(), T_prior=None, prior_origin="dr"):
            calls.append(prior_origin)
            ok = (prior_origin == "chain") == chained
            return Verdict("closure" if ok else "ambiguous", lc if ok else None, None, [], None)
        det._verifier.verify = verify
        det.chain.prior = lambda *a: ChainedPrior(T, np.eye(6) * 0.01, (1, 0))
        out = []
        det._register(s, t, None, 20, out)
        return calls, out, det

    calls, out, det = run(5.0, chained=False)  # within DR's rigid gate: kept and an anchor
    assert calls == ["dr"] and len(out) == 1 and len(det.chain) == 1 and det.stats.chain_unanchored == 0
    calls, out, det = run(80.0, chained=False)  # outside it (8 sigma): kept (the verifier said so), never chained through
    assert len(out) == 1 and len(det.chain) == 0 and det.stats.chain_unanchored == 1
    calls, out, det = run(5.0, chained=True)  # DR's verification failed, the chained one verified inside DR's gate
    assert calls == ["dr", "chain"] and len(out) == 1 and det.stats.chain_closures == 1
    calls, out, det = run(80.0, chained=True)  # the chained pose DR cannot explain: not kept
    assert calls == ["dr", "chain"] and out == [] and det.stats.chain_dr_implausible == 1
    assert det.stats.chain_closures == 0 and det.stats.rejected["ambiguous"] == 1  # DR's verdict stands
