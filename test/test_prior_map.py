"""Prior maps without the simulator's repeat run: loading (and its errors), the message contract, the graph's fixed
prior poses and the detector's relocalisation, each against ground truth built here."""
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.backend import PoseGraph
from bathy_lc_ros.config.backend import BackendConfig
from bathy_lc_ros.config.prior_map import PriorMapConfig
from bathy_lc_ros.detection.prior_map import PriorMapSearch
from bathy_lc_ros.ingest.prior_map import (PriorMapError, from_message_ids, load_prior_maps, prior_id, split_id,
                                           to_message_ids, weights_sha256)
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader
from bathy_lc_ros.types import LoopClosure, Submap, SubmapFeatures
from bathy_lc_ros.verification.drift import DriftModel, DriftTrack, chi2_threshold
from helpers.missions import rewritten_copy
from helpers.processed import small_processed


def cli(*args):
    return subprocess.run([sys.executable, "-m", "bathy_lc_ros", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


# ------------------------------------------------------------------ loading


def test_output_bag_loads_as_prior_map_with_its_cached_features(tmp_path_factory):
    p = small_processed(tmp_path_factory)
    sha = weights_sha256(p.weights)
    (pm,) = load_prior_maps([p.output_bag], p.config.topics, sha)
    assert pm.name == p.output_bag.name and len(pm.submaps) == len(p.result.submaps)
    assert pm.features_cached == len(pm.submaps)  # every submap's features were written by process
    by_id = {s.id: s for s in p.result.submaps}
    for t in pm.submaps:
        k, own = split_id(t.id)
        assert k == 0 and pm.own_ids[t.id] == own
        np.testing.assert_allclose(t.T_odom_submap, p.result.submap_poses_map[own], atol=1e-9)  # corrected pose
        f0 = by_id[own].features
        for a, b in zip(t.features, f0):
            np.testing.assert_array_equal(a, np.asarray(b, dtype=np.float32))
    (other,) = load_prior_maps([p.output_bag], p.config.topics, "0" * 64)  # other weights: re-embed
    assert other.features_cached == 0 and all(t.features is None for t in other.submaps)
    a, b = load_prior_maps([p.output_bag, p.output_bag], p.config.topics)
    assert (a.name, b.name) == (p.output_bag.name, p.output_bag.name + "-2")  # two maps, two names


def test_bad_prior_maps_fail_naming_the_problem(tmp_path_factory, tmp_path):
    p = small_processed(tmp_path_factory)
    with pytest.raises(PriorMapError, match="prior map not found"):
        load_prior_maps([tmp_path / "nope"])
    (tmp_path / "junk").mkdir()
    with pytest.raises(PriorMapError, match="junk"):
        load_prior_maps([tmp_path / "junk"])
    with pytest.raises(PriorMapError, match="no /submaps topic.*bathy-lc process"):
        load_prior_maps([p.mission_bag])  # a mission bag, not an output bag
    no_poses = rewritten_copy(p.output_bag, tmp_path / "no_poses", drop=lambda t, m: t == "/slam/submap_poses")
    with pytest.raises(PriorMapError, match="no /slam/submap_poses"):
        load_prior_maps([no_poses])
    no_submaps = rewritten_copy(p.output_bag, tmp_path / "no_submaps", drop=lambda t, m: t == "/submaps")
    with pytest.raises(PriorMapError, match="no /submaps"):
        load_prior_maps([no_submaps])


def test_process_refuses_a_bad_prior_map_before_any_work(tmp_path_factory, tmp_path):
    p = small_processed(tmp_path_factory)
    for bad, why in ((tmp_path / "missing", "prior map not found"), (p.mission_bag, "no /submaps topic")):
        r = cli("process", p.mission_bag, "--output", tmp_path / "out", "--prior-map", bad, "--no-progress")
        assert r.returncode == 2 and why in r.stderr, r.stderr[-2000:]
        assert "Traceback" not in r.stderr and not (tmp_path / "out").exists()
    r = cli("process", p.mission_bag, "--output", tmp_path / "out", "--prior-map", p.output_bag,
            "--prior-map-offset-m", "-5", "--no-progress")
    assert r.returncode == 2 and "prior_map.offset_m" in r.stderr


# ------------------------------------------------------------------ messages


def test_loop_closure_target_map_round_trip_and_old_messages():
    lc = LoopClosure(7, prior_id(1, 42), 10, 5, np.eye(4), np.eye(6), 12, 1.0, 0.5, target_map="survey_a")
    maps = [replace_map("survey_b", 0), replace_map("survey_a", 1)]
    wire = to_message_ids(lc, maps)
    assert (wire.target_id, wire.target_map) == (42, "survey_a")
    back = M.loop_closure_from_msg(M.loop_closure_msg(wire))
    assert (back.target_id, back.target_map) == (42, "survey_a")
    assert from_message_ids(back, maps).target_id == prior_id(1, 42)
    with pytest.raises(ValueError, match="survey_c"):
        from_message_ids(replace(back, target_map="survey_c"), maps)
    msg = M.loop_closure_msg(replace(lc, target_id=3, target_map=""))
    del msg.target_map  # a message of bathy_lc_msgs 0.1.0 has no such field
    assert M.loop_closure_from_msg(msg).target_map == ""


def test_loop_closure_distortion_round_trip_and_old_messages():
    """The verifier's DR-distortion measurement travels with the closure (the back-end node's bias factor needs
    it); none is none; messages before bathy_lc_msgs 0.3.0 have neither field; a half-filled one is refused."""
    from bathy_lc_ros.nodes.validation import BadMessage, check_loop_closure

    C = np.array([[4e-6, 1e-7], [1e-7, 9e-6]])
    lc = LoopClosure(7, 3, 10, 5, np.eye(4), np.eye(6), 12, 1.0, 0.5, distortion=np.array([0.007, -0.004]),
                     distortion_covariance=C)
    back = check_loop_closure(M.loop_closure_msg(lc), "odom")
    np.testing.assert_array_equal(back.distortion, [0.007, -0.004])
    np.testing.assert_array_equal(back.distortion_covariance, C)
    none = M.loop_closure_from_msg(M.loop_closure_msg(replace(lc, distortion=None, distortion_covariance=None)))
    assert none.distortion is None and none.distortion_covariance is None
    old = M.loop_closure_msg(lc)
    del old.distortion, old.distortion_covariance  # bathy_lc_msgs 0.2.0
    assert M.loop_closure_from_msg(old).distortion is None
    half = M.loop_closure_msg(lc)
    half.distortion_covariance = np.zeros(0)
    with pytest.raises(BadMessage, match="bad_distortion.*2 values.*4") as e:
        check_loop_closure(half, "odom")
    assert e.value.reason == "bad_distortion"
    nan = M.loop_closure_msg(replace(lc, distortion=np.array([np.nan, 0.0])))
    with pytest.raises(BadMessage, match="non-finite distortion"):
        check_loop_closure(nan, "odom")


def replace_map(name, index):
    from bathy_lc_ros.ingest.prior_map import PriorMap

    return PriorMap(name, None, index, [])


def test_submap_features_message_round_trip(rng):
    f = SubmapFeatures(rng.normal(size=(50, 3)).astype(np.float32), rng.random(50).astype(np.float32),
                       rng.normal(size=(50, 16)).astype(np.float32))
    sid, sha, g = M.submap_features_from_msg(M.submap_features_msg(9, 123, f, "abc"))
    assert (sid, sha) == (9, "abc")
    for a, b in zip(f, g):
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------ back-end


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _lawnmower(n=40, spacing=25.0):
    """True poses of a 2-line survey (x east along the lines, back on y = 60)."""
    out = []
    for i in range(n):
        if i < n // 2:
            out.append(geo.make_T(t=[i * spacing, 0.0, -50.0]))
        else:
            out.append(geo.make_T(Rz(np.pi), t=[(n - 1 - i) * spacing, 60.0, -50.0]))
    return out


def test_graph_corrects_the_mission_onto_fixed_prior_poses():
    rng = np.random.default_rng(3)
    truth = _lawnmower()
    prior = [Submap(prior_id(0, i), 1000 + i, T, 0, 0, np.zeros((10, 3)), 0.0) for i, T in enumerate(truth)]
    offset = geo.make_T(Rz(np.radians(0.5)), t=[120.0, -90.0, 0.5])  # the DR frame is 150 m off
    g = PoseGraph()
    g.add_prior_map(prior, PriorMapConfig(offset_m=400.0))
    for i, T in enumerate(truth):  # this mission re-runs the same lines: DR = offset * truth (+ noise)
        T_dr = offset @ T @ geo.make_T(t=rng.normal(0, 0.05, 3))
        g.add_submap(i, 10**6 + i, T_dr, travelled_m=25.0 * i)
    closures = 0
    for i in range(0, len(truth), 3):  # closures onto the prior map: the true relative pose, with noise
        T_ts = geo.inv(truth[i]) @ truth[i] @ geo.make_T(t=rng.normal(0, 0.05, 3))
        lc = LoopClosure(i, prior_id(0, i), 10**6 + i, 1000 + i, T_ts, np.diag([0.01] * 3 + [1e-5] * 3), 20,
                         1.0, 0.2, target_map="m")
        closures += g.add_loop_closure(lc)
    assert closures == len(range(0, len(truth), 3))
    poses = g.optimized_poses()
    assert sorted(poses) == list(range(len(truth)))  # this mission only
    err = [np.linalg.norm(poses[i][:3, 3] - T[:3, 3]) for i, T in enumerate(truth)]
    assert max(err) < 0.5, err  # from 150 m off to the prior map's frame
    assert g.stats["submaps"] == len(truth) and g.stats["prior_submaps"] == len(truth)
    held = g.prior_poses()
    assert sorted(held) == [t.id for t in prior] and all(np.allclose(held[t.id], t.T_odom_submap, atol=0.1) for t in prior)


def test_joint_prior_graph_is_corrected_by_a_better_mission_instead_of_bending_it():
    """A prior map whose DR drifted (its corrected poses = its DR: it found no closures) and a repeat whose DR is
    good: `fixed` bends the repeat onto the prior's error, `joint` (the prior's DR chain re-optimised with the
    repeat) lands between them, weighted by their drift models."""
    rng = np.random.default_rng(5)
    truth = _lawnmower()
    bend = [geo.make_T(t=[0.0, 0.004 * (25.0 * i) ** 1.3, 0.0]) @ T for i, T in enumerate(truth)]  # up to ~14 m
    prior = [Submap(prior_id(0, i), 1000 + i, T, 0, 0, np.zeros((10, 3)), 0.0) for i, T in enumerate(bend)]
    dr = {t.id: (t.T_odom_submap, 25.0 * i) for i, t in enumerate(prior)}
    cov = np.diag([0.01] * 3 + [1e-5] * 3)
    errs = {}
    for mode in ("fixed", "joint"):
        g = PoseGraph()
        g.add_prior_map(prior, PriorMapConfig(poses=mode), *((dr, []) if mode == "joint" else ()))
        for i, T in enumerate(truth):
            g.add_submap(i, 10**6 + i, T @ geo.make_T(t=rng.normal(0, 0.02, 3)), travelled_m=25.0 * i)
        for i in range(2, len(truth), 4):
            T_true = geo.inv(truth[i]) @ truth[i]
            g.add_loop_closure(LoopClosure(i, prior_id(0, i), 10**6 + i, 1000 + i, T_true, cov, 20, 1, 1,
                                           target_map="m"))
        poses = g.optimized_poses()
        errs[mode] = max(np.linalg.norm(poses[i][:3, 3] - T[:3, 3]) for i, T in enumerate(truth))
        if mode == "joint":
            held = g.prior_poses()  # the prior map moved towards the truth too
            assert max(np.linalg.norm(held[t.id][:3, 3] - truth[i][:3, 3]) for i, t in enumerate(prior)) < 0.8 * max(
                np.linalg.norm(b[:3, 3] - T[:3, 3]) for b, T in zip(bend, truth))
    assert errs["fixed"] > 8.0  # bent onto the prior map's error
    assert errs["joint"] < 0.6 * errs["fixed"], errs


def test_a_joint_prior_map_s_own_closures_do_not_measure_this_mission_s_dr_bias():
    """The prior mission's closures carry their (shear, stretch) (its own DR's, another vehicle run): re-judged in a
    joint graph, they go in as relative poses but never as a measurement of this mission's course bias (which does
    not exist yet when they are added)."""
    truth = _lawnmower()
    prior = [Submap(prior_id(0, i), 1000 + i, T, 0, 0, np.zeros((10, 3)), 0.0) for i, T in enumerate(truth)]
    dr = {t.id: (t.T_odom_submap, 25.0 * i) for i, t in enumerate(prior)}
    cov = np.diag([0.01] * 3 + [1e-5] * 3)
    n = len(truth)
    own = [LoopClosure(prior_id(0, n - 1 - i), prior_id(0, i), 1000 + n - 1 - i, 1000 + i,
                       geo.inv(truth[i]) @ truth[n - 1 - i], cov, 20, 1, 1,
                       distortion=np.array([np.radians(3.0), 0.0]), distortion_covariance=np.diag([1e-6, 1e-6]))
           for i in range(0, n // 2 - 1, 3)]
    g = PoseGraph(BackendConfig(distortion_bias="course", distortion_bias_min_closures=1))
    g.add_prior_map(prior, PriorMapConfig(poses="joint"), dr, own)
    assert g.stats["closures_accepted"] == len(own)
    for i, T in enumerate(truth):
        g.add_submap(i, 10**6 + i, T, travelled_m=25.0 * i)
    assert abs(g.dr_bias().course_rad) < np.radians(0.01)  # the prior's 3 deg shear is not this mission's


def test_graph_keeps_the_correct_prior_closures_against_agreeing_wrong_ones():
    rng = np.random.default_rng(4)
    truth = _lawnmower()
    prior = [Submap(prior_id(0, i), 1000 + i, T, 0, 0, np.zeros((10, 3)), 0.0) for i, T in enumerate(truth)]
    g = PoseGraph()
    g.add_prior_map(prior, PriorMapConfig(offset_m=200.0))
    for i, T in enumerate(truth):
        g.add_submap(i, 10**6 + i, T @ geo.make_T(t=rng.normal(0, 0.05, 3)), travelled_m=25.0 * i)
    cov = np.diag([0.01] * 3 + [1e-5] * 3)
    wrong_shift = geo.make_T(t=[50.0, 0.0, 0.0])  # a periodic seabed: one along-track period off, all agree
    for i in (2, 5, 8):
        g.add_loop_closure(LoopClosure(i, prior_id(0, i), 10**6 + i, 1000 + i, wrong_shift, cov, 20, 1, 1, target_map="m"))
    for i in (11, 14, 17, 23, 26, 29):
        g.add_loop_closure(LoopClosure(i, prior_id(0, i), 10**6 + i, 1000 + i, np.eye(4), cov, 20, 1, 1, target_map="m"))
    kept = {p for p, s in g.closure_status().items() if s == "kept"}
    assert kept == {(i, prior_id(0, i)) for i in (11, 14, 17, 23, 26, 29)}
    poses = g.optimized_poses()
    assert max(np.linalg.norm(poses[i][:3, 3] - T[:3, 3]) for i, T in enumerate(truth)) < 0.5


# ------------------------------------------------------------------ detector relocalisation


def _search(anchor_closures=2):
    track = DriftTrack(DriftModel())
    return PriorMapSearch(track, PriorMapConfig(offset_m=300.0, anchor_closures=anchor_closures),
                          chi2_threshold(6, 0.999)), track


def test_relocalisation_needs_agreeing_closures_and_then_shrinks_the_search():
    truth = _lawnmower()
    offset = geo.make_T(t=[100.0, 100.0, 0.0])
    search, track = _search()
    pm = replace_map("m", 0)
    pm.submaps = [Submap(prior_id(0, i), i, T, 0, 0, np.zeros((10, 3)), 0.0) for i, T in enumerate(truth)]
    search.add_map(pm)
    subs = []
    for i, T in enumerate(truth):
        s = Submap(i, 10**6 + i, offset @ T, 0, 0, np.zeros((10, 3)), 25.0 * i)
        track.add(s.id, s.T_odom_submap, s.travelled_m)
        subs.append(s)

    def closure(i, T_err=np.eye(4)):
        return LoopClosure(i, prior_id(0, i), 0, 0, T_err, np.diag([0.04] * 3 + [1e-5] * 3), 20, 1, 1)

    T0, C0 = search.predict(subs[0])
    assert np.allclose(T0, subs[0].T_odom_submap) and np.sqrt(C0[0, 0]) > 100  # DR, uncertain by the bound
    search.closures_found(subs[0], [closure(0)])
    assert not search.relocalised  # one closure alone does not anchor
    search.closures_found(subs[3], [closure(3, geo.make_T(t=[30.0, 0, 0]))])  # disagrees by 30 m
    assert not search.relocalised
    search.closures_found(subs[6], [closure(6)])  # agrees with the first under DR
    assert search.relocalised
    T9, C9 = search.predict(subs[9])
    assert np.linalg.norm(T9[:3, 3] - truth[9][:3, 3]) < 0.01  # in the prior map's frame, not DR's
    drift = np.sqrt(np.linalg.eigvalsh(track.relative_covariance(6, 9)[:2, :2]).max())
    assert np.sqrt(np.linalg.eigvalsh(C9[:2, :2]).max()) == pytest.approx(np.hypot(0.2, drift), rel=0.05)
    cand = search.candidates(T9, C9, replace_candidates())
    assert prior_id(0, 9) in cand and len(cand) < len(truth) // 2


def replace_candidates():
    from bathy_lc_ros.config.detection import CandidateConfig

    return CandidateConfig()
