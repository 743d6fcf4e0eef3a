"""`bathy-lc process` on a simulated `tiny` mission cut to two lines and its revisit line (helpers.missions), checked
against ground truth (only the test reads /gt/odom)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader
from bathy_lc_ros.sim.mission import interpolate_poses
from helpers.missions import short_tiny_args

WEIGHTS = os.environ.get("BATHY_LC_TEST_WEIGHTS")  # default: the shipped weights


def cli(*args, timeout=900):
    cmd = [sys.executable, "-m", "bathy_lc_ros", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="session")
def tiny_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "mission"
    r = cli("simulate", *short_tiny_args(out.parent), "--seed", "0", "--output", out, "--no-progress",
            "--no-figure")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="session")
def processed(tiny_bag, tmp_path_factory):
    d = tmp_path_factory.mktemp("processed")
    extra = ["--weights", WEIGHTS] if WEIGHTS else []
    r = cli("process", tiny_bag, "--output", d / "out", "--report", d / "report", "--no-progress", *extra)
    assert r.returncode == 0, r.stderr[-3000:]
    return d


def read_outputs(bag):
    with BagReader(bag) as r:
        submaps = {m.msg.id: M.submap_from_msg(m.msg) for m in r.messages(["/submaps"])}
        closures = [M.loop_closure_from_msg(m.msg) for m in r.messages(["/loop_closures"])]
        paths = [M.trajectory_from_path(m.msg) for m in r.messages(["/slam/path"])]
    return submaps, closures, paths


def closure_errors(tiny_bag, closures):
    with BagReader(tiny_bag) as r:
        st, Ts = zip(*[(M.stamp_ns(m.msg.header.stamp), M.T_from_pose_msg(m.msg.pose.pose))
                       for m in r.messages(["/gt/odom"])])
    from bathy_lc_ros.types import Trajectory
    gt = Trajectory(np.array(st), np.array(Ts))
    errs = []
    for lc in closures:
        T_t, T_s = interpolate_poses(gt, np.array([lc.target_stamp_ns, lc.source_stamp_ns]))
        errs.append(geo.pose_error(lc.T_target_source, geo.inv(T_t) @ T_s))
    return np.array(errs).reshape(-1, 2)


@pytest.mark.timeout(1200)
def test_process_finds_accurate_closures_and_no_gross_errors(tiny_bag, processed):
    submaps, closures, paths = read_outputs(processed / "out")
    assert len(submaps) > 20 and sorted(submaps) == list(range(len(submaps)))
    assert closures, "no loop closure found on the tiny mission"
    errs = closure_errors(tiny_bag, closures)
    good = (errs[:, 0] <= 1.0) & (errs[:, 1] <= 1.0)
    assert good.any(), f"no closure within 1 m / 1 deg of ground truth: {errs.round(2).tolist()}"
    assert (errs[:, 0] <= 2.0).all() and (errs[:, 1] <= 2.0).all(), errs.round(2).tolist()  # every published one
    for lc in closures:
        assert lc.source_id in submaps and lc.target_id in submaps and lc.target_id < lc.source_id
        assert np.all(np.linalg.eigvalsh(lc.covariance) > 0)
        assert lc.source_stamp_ns == submaps[lc.source_id].stamp_ns
    # the Roman & Singh consistency (it includes the sampling distance, so single closures may tie) improves overall
    assert np.mean([lc.consistency_rms_after for lc in closures]) < np.mean([lc.consistency_rms_before
                                                                              for lc in closures])
    # the corrected path: one message, in map, at least one pose per submap centre
    assert len(paths) == 1
    stamps = set(paths[0].stamps_ns.tolist())
    assert all(s.stamp_ns in stamps for s in submaps.values())


@pytest.mark.timeout(1200)
def test_report_files(processed):
    rep = processed / "report"
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["closures_accepted"] >= 1 and summary["submaps"] > 20
    for name in ("config.yaml", "trajectory.png"):
        assert (rep / name).is_file()
    assert list(rep.glob("closure_*.png")) and list(rep.glob("matches_*.png"))


def test_missing_bag_is_one_clear_line(tmp_path):
    r = cli("process", tmp_path / "nope", "--output", tmp_path / "out")
    assert r.returncode == 2
    assert "input bag not found" in r.stderr and "Traceback" not in r.stderr


def test_cli_pins_blas_threads_unless_the_user_chose(monkeypatch):
    from bathy_lc_ros.cli import BLAS_THREAD_VARS, pin_blas_threads
    for var in BLAS_THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    pin_blas_threads()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1" and os.environ["MKL_NUM_THREADS"] == "1"
    assert os.environ["OMP_NUM_THREADS"] == "2"


@pytest.mark.timeout(600)
def test_repeat_survey_relocalises_onto_the_prior_map_150_m_off(tiny_bag, processed, tmp_path):
    """A repeat survey of (short) `tiny` seed 0 (seed 1, lines 40 m aside) whose DR starts 150 m from the truth, processed
    with seed 0's output bag as its prior map and `--prior-map-offset-m 200`: it must find the offset itself
    (GICP from 150 m off does not converge) and then close onto the prior map, every such closure within 2 m / 2 deg
    of the truth (both missions' /gt/odom), recall >= 0.3 of the submaps that overlap the prior map, and the
    corrected ATE (no alignment: both truths share the world frame) <= 0.3 x DR's."""
    from bathy_lc_ros.config.evaluation import EvaluationConfig
    from bathy_lc_ros.config.pipeline import PipelineConfig
    from bathy_lc_ros.config.prior_map import PriorMapConfig
    from bathy_lc_ros.evaluation.ground_truth import GroundTruth
    from bathy_lc_ros.evaluation.prior_map import evaluate_prior_map
    from bathy_lc_ros.pipeline import OfflinePipeline

    bag = tmp_path / "repeat"
    r = cli("simulate", *short_tiny_args(tmp_path), "--seed", "1", "--repeat-of", "0", "--line-offset", "40",
            "--start-error-m", "150", "--output", bag, "--no-progress", "--no-figure")
    assert r.returncode == 0, r.stderr
    cfg = PipelineConfig(prior_map=PriorMapConfig(bags=(str(processed / "out"),), offset_m=200.0))
    if WEIGHTS:
        from dataclasses import replace
        cfg = replace(cfg, embedding=replace(cfg.embedding, weights=WEIGHTS))
    res = OfflinePipeline(cfg).run(bag, tmp_path / "out", progress=False)
    assert res.prior_maps[0].features_cached == len(res.prior_maps[0].submaps)  # no network for the prior map
    o = evaluate_prior_map(res, GroundTruth.from_bag(bag), [GroundTruth.from_bag(tiny_bag)],
                           EvaluationConfig(pipeline=cfg))
    print(f"\nrepeat 150 m off: {o['correct']}/{o['closures']} closures onto the prior map correct, recall "
          f"{o['recall']:.2f} of {o['positive_sources']}, ATE {o['ate_dr_m']:.1f} -> {o['ate_corrected_m']:.1f} m")
    assert o["ate_dr_m"] > 100  # the start error is real
    assert o["wrong"] == 0, [c for c in o["closure_list"] if not c["correct"]]
    assert o["positive_sources"] > 30 and o["recall"] >= 0.3  # (measured 45 / 0.96)
    assert o["ate_corrected_m"] <= 0.3 * o["ate_dr_m"]
    _s, closures, _p = read_outputs(tmp_path / "out")  # on the wire: the prior's own ids and the map's name
    onto = [lc for lc in closures if lc.target_map]
    assert len(onto) == o["closures"] and {lc.target_map for lc in onto} == {"out"}
    assert all(0 <= lc.target_id < 10**6 for lc in onto)
