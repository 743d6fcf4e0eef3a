"""End to end over ROS 2: `bathy-lc replay` of a simulated `tiny` mission into the three installed nodes
(separate processes, exactly what `ros2 run` starts, with --params-file), and an independent rclpy process
standing in for a SLAM stack; its submaps and loop closures must equal those of `bathy-lc process` on the
same bag, and /slam/path must hold at least one pose per submap. The mission is a repeat survey (seed 1, lines
40 m aside) of `tiny` seed 0, both cut to tiny's first two lines and its revisit line (`short_tiny_args`), whose
`process` output is the prior map of both sides (`prior_map.bags`): the closures onto it (with their
`target_map`) must be the same too.

The network is a seeded random-init one with a smaller input (2048 points), written by the test and given to
both sides (`--weights` / `embedding.weights`): ~4x cheaper to embed than the shipped default weights, and
it finds more closures (68 on the short repeat: 44 onto the prior map), so the closure comparison is stronger;
BATHY_LC_E2E_WEIGHTS=default runs it with the shipped weights instead (test_nodes_replay's `live` test loads
those in a node). To fit the 2-core test budget both sides also run the same lighter configuration (random
subsampling instead of farthest-point sampling, one torch thread): the comparison is of the ROS adapters
against the offline runner, for any configuration. The replay runs at 20x (BATHY_LC_E2E_RATE) with deep
queues (the nodes take the burst while `process` runs alongside, niced, on the same 2 cores).
"""
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, ros_env
from helpers.missions import short_tiny_args
from helpers.ros_procs import Listener, Proc, node
from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader

SIMULATE = ROOT / "bathy_lc_ros" / "commands" / "simulate.py"
DOMAIN = 64
RATE = float(os.environ.get("BATHY_LC_E2E_RATE", "20"))  # replay speed
LIGHT = """/**:
  ros__parameters:
    submaps:
      downsample: random
    embedding:
      num_threads: 1
"""
PRIOR = """    prior_map:
      bags: ["{bag}"]
"""
NODE_ONLY = """/**:
  ros__parameters:
    ros:
      flush_idle_s: 3.0
      sensor_qos_depth: 30000
      diagnostics_period_s: 0.5
"""


def cli(*args, timeout=600, env=None):
    return subprocess.run([sys.executable, "-m", "bathy_lc_ros", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def simulate(out, *args):
    if not SIMULATE.exists():
        pytest.skip("bathy_lc_ros/commands/simulate.py does not exist yet (the simulator is being finished): "
                    "no tiny mission bag to replay")
    r = cli("simulate", *short_tiny_args(Path(out).parent), "--output", out, "--no-progress", "--no-figure", *args)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


@pytest.fixture(scope="session")
def tiny_mission(tmp_path_factory):
    """The replayed mission: a repeat survey of `tiny` seed 0 (the prior map's mission)."""
    return simulate(tmp_path_factory.mktemp("e2e_tiny") / "mission", "--seed", "1", "--repeat-of", "0",
                    "--line-offset", "40")


@pytest.fixture(scope="session")
def prior_map(tmp_path_factory, weights):
    """`bathy-lc process` of `tiny` seed 0 with the test's configuration and network: the prior map."""
    d = tmp_path_factory.mktemp("e2e_prior")
    simulate(d / "mission", "--seed", "0")
    (d / "light.yaml").write_text(LIGHT)
    extra = ["--weights", str(weights)] if weights else []
    r = cli("process", d / "mission", "--output", d / "processed", "--config", d / "light.yaml", "--no-progress",
            *extra)
    assert r.returncode == 0, r.stderr[-3000:]
    return d / "processed"


@pytest.fixture(scope="session")
def weights(tmp_path_factory):
    """A seeded random-init network (the same file for both sides); BATHY_LC_E2E_WEIGHTS=default: the shipped
    default weights (None: the nodes' `embedding.weights` stays empty, i.e. the default)."""
    from bathy_lc_ros.learning.weights import DEFAULT_WEIGHTS

    if os.environ.get("BATHY_LC_E2E_WEIGHTS") == "default":
        if not Path(DEFAULT_WEIGHTS).is_file():
            pytest.skip(f"no shipped default weights at {DEFAULT_WEIGHTS}")
        return None
    import torch
    from dataclasses import replace

    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.learning.weights import save_weights

    torch.manual_seed(0)
    cfg = replace(ModelConfig(), num_points=2048, num_keypoints=256)  # smaller input: a faster test
    return save_weights(BathyNet(cfg), tmp_path_factory.mktemp("e2e_weights") / "random_init.safetensors",
                        metadata={"note": "seeded random init for test_e2e_ros"})


def start_offline(bag, out, config, weights, log_dir):
    """`bathy-lc process` in the background, niced: it uses what the ROS side leaves of the 2 cores."""
    extra = ["--weights", str(weights)] if weights else []
    cmd = ["nice", "-n", "5", sys.executable, "-m", "bathy_lc_ros", "process", str(bag), "--output", str(out),
           "--config", str(config), "--no-progress", *extra]
    return Proc("process", cmd, dict(os.environ), log_dir)


def offline_results(proc, out):
    rc = proc.p.wait(600)
    assert rc == 0, proc.log()
    with BagReader(out) as rd:  # (BagReader.messages of an absent topic yields every topic: ask only present ones)
        submaps = {m.msg.id: m.msg for m in rd.messages(["/submaps"])}
        closures = ([M.loop_closure_from_msg(m.msg) for m in rd.messages(["/loop_closures"])]
                    if "/loop_closures" in rd.topics else [])
    return submaps, closures


def T_of(pose):
    return geo.T_from_pose(pose[:3], pose[3:])


@pytest.mark.timeout(900)
def test_nodes_reproduce_process_over_ros(tiny_mission, prior_map, weights, tmp_path):
    import hashlib

    light = tmp_path / "light.yaml"
    light.write_text(LIGHT + PRIOR.format(bag=prior_map))
    node_only = tmp_path / "node_only.yaml"
    node_only.write_text(NODE_ONLY)
    env = ros_env(DOMAIN)
    logs = tmp_path / "logs"
    logs.mkdir()
    t0 = time.monotonic()
    off_proc = start_offline(tiny_mission, tmp_path / "processed", light, weights, logs)
    params = ["--params-file", str(light), "--params-file", str(node_only)]
    wparams = ["-p", f"embedding.weights:={weights}"] if weights else []
    listener = Listener(env, logs)
    procs = [node("backend", env, logs, *params), node("detector", env, logs, *params, *wparams),
             node("submap_builder", env, logs, *params)]
    replay = None
    try:
        assert listener.wait(lambda: listener.of("ready"), 60, procs), "listener did not start"
        t1 = time.monotonic()
        replay = Proc("replay", [sys.executable, "-m", "bathy_lc_ros", "replay", str(tiny_mission),
                                 "--rate", str(RATE), "--clock", "--qos-depth", "30000", "--ack-timeout", "300",
                                 "--topics", "/mbes/pings", "/dr/odom", "/tf_static",
                                 "--wait-for", "/mbes/pings", "/dr/odom=3", "--wait-timeout", "120"], env, logs)

        def done():  # the replay ended, the builder flushed, and every submap went through both nodes
            b, d, k = (listener.diagnostics(x) for x in ("submap_builder", "detector", "backend"))
            pub = int(b.get("published.submaps", -1))
            paths = listener.of("path")
            return (not replay.alive() and int(b.get("flushes", 0)) >= 1 and pub > 0
                    and len(listener.of("submaps")) == pub and int(d.get("processed.submaps", 0)) == pub
                    and d.get("queue.submaps") == "0" and d.get("busy") == "0"
                    and len(listener.of("loop_closures")) == int(d.get("published.loop_closures", 0))
                    and int(k.get("graph.submaps", 0)) == pub and bool(paths) and paths[-1]["n"] >= pub)

        finished = listener.wait(done, 600, procs)
        t_ros = time.monotonic() - t1
        time.sleep(1.5)  # anything late would show up now
        replay_rc = replay.p.wait(60)
        assert finished, (f"ROS run incomplete after {t_ros:.0f} s: {len(listener.of('submaps'))} submaps; "
                          f"detector {listener.diagnostics('detector')}\n"
                          f"builder {listener.diagnostics('submap_builder')}\n{replay.log()}\n{procs[1].log()}")
    finally:
        rcs = {p.name: p.stop() for p in procs + ([replay] if replay else [])}
        listener.stop()
    print(f"\nROS run {t_ros:.0f} s; replay: {replay.log().strip().splitlines()[-1]}")
    assert replay_rc == 0, replay.log()
    assert all(rc == 0 for rc in rcs.values()), (rcs, [p.log() for p in procs])
    off_submaps, off_closures = offline_results(off_proc, tmp_path / "processed")
    t_all = time.monotonic() - t0
    n = len(off_submaps)
    assert n > 20
    print(f"offline run alongside: all done after {t_all:.0f} s; {n} submaps, {len(off_closures)} closures offline")

    # every ping reached the builder; nothing was bad
    b = listener.diagnostics("submap_builder")
    with BagReader(tiny_mission) as rd:
        assert int(b["received.pings"]) == rd.message_count("/mbes/pings")
        assert int(b["received.odom"]) == rd.message_count("/dr/odom")
    assert not [k for k in b if k.startswith("bad.")], b
    assert b["extrinsic_source"].startswith("/tf_static")  # read through the tf2_msgs shim here
    assert listener.diagnostics("detector").get("travelled_source") == "message"  # Submap.travelled_m is on the wire

    # identical submaps (ids, stamps, poses, the cloud bytes)
    got = {d["id"]: d for d in listener.of("submaps")}
    assert sorted(got) == sorted(off_submaps)
    for i, msg in off_submaps.items():
        d = got[i]
        assert d["stamp"] == M.stamp_ns(msg.header.stamp) and d["first"] == M.stamp_ns(msg.first_ping_stamp)
        assert d["last"] == M.stamp_ns(msg.last_ping_stamp)
        np.testing.assert_allclose(T_of(d["pose"]), M.T_from_pose_msg(msg.pose), atol=1e-9)
        assert d["sha"] == hashlib.sha1(bytes(msg.cloud.data)).hexdigest(), f"submap {i} cloud differs"

    # the same closures: ids, and transforms within 1 cm / 0.01 deg
    ros = {(d["source_id"], d["target_id"], d["target_map"]): d for d in listener.of("loop_closures")}
    assert sorted(ros) == sorted((lc.source_id, lc.target_id, lc.target_map) for lc in off_closures)
    onto_prior = [lc for lc in off_closures if lc.target_map]
    assert onto_prior and {lc.target_map for lc in onto_prior} == {prior_map.name}, "no closure onto the prior map"
    assert len(onto_prior) < len(off_closures), "no closure within the mission"
    for lc in off_closures:
        d = ros[(lc.source_id, lc.target_id, lc.target_map)]
        dt, dr = geo.pose_error(T_of(d["pose"]), lc.T_target_source)
        assert dt <= 0.01 and dr <= 0.01, (lc.source_id, lc.target_id, dt, dr)
        assert d["num_matches"] == lc.num_matches and d["frame"] == "odom"
        assert (d["source_stamp"], d["target_stamp"]) == (lc.source_stamp_ns, lc.target_stamp_ns)

    # the closures onto the prior map against both missions' ground truth (the repeat's lines 40 m aside, DR within
    # the default 20 m offset bound): none wrong, at least half the overlapping submaps closed, ATE <= 0.6 x DR's
    judged = judge_prior_closures(tiny_mission, prior_map, tmp_path / "processed", off_submaps, onto_prior)
    print(f"onto the prior map: {judged}")
    assert judged["wrong"] == 0 and judged["recall"] >= 0.5 and judged["ate_corrected_m"] <= 0.6 * judged["ate_dr_m"]

    # /slam/path: in map, at least one pose per submap centre; map -> odom on /tf
    path = listener.of("path")[-1]
    assert path["frame"] == "map" and path["frames"] == ["map"]
    assert {M.stamp_ns(m.header.stamp) for m in off_submaps.values()} <= set(path["stamps"])
    assert listener.of("submap_poses")[-1]["n"] == n
    tf = listener.of("tf")
    assert tf and tf[-1]["parent"] == "map" and tf[-1]["child"] == "odom"
    print(f"closures over ROS: {len(ros)} (offline {len(off_closures)}, {len(onto_prior)} onto the prior map); "
          f"path poses {path['n']}")


def judge_prior_closures(mission, prior_map, out, submaps, onto_prior) -> dict:
    """Recall / wrong closures onto the prior map and ATE (no alignment) from the offline output bag."""
    from bathy_lc_ros.config.evaluation import EvaluationConfig
    from bathy_lc_ros.evaluation.ground_truth import GroundTruth, overlap_fraction, place
    from bathy_lc_ros.evaluation.metrics import ate, relative_pose_error
    from bathy_lc_ros.ingest.prior_map import load_prior_maps

    cfg = EvaluationConfig()
    gt, gt_prior = GroundTruth.from_bag(mission), GroundTruth.from_bag(prior_map.parent / "mission")
    (pm,) = load_prior_maps([prior_map])
    own = {pm.own_ids[t.id]: t for t in pm.submaps}
    prior_world = [place(t, gt_prior.pose(t.stamp_ns)) for t in pm.submaps]
    positives = set()
    for i, msg in submaps.items():
        sm = M.submap_from_msg(msg)
        Ps = place(sm, gt.pose(sm.stamp_ns))
        if any(overlap_fraction(Ps, Pt, cfg.overlap.distance_m) >= cfg.overlap.positive_min_fraction
               for Pt in prior_world if np.hypot(*(Pt.mean(0)[:2] - Ps.mean(0)[:2])) < 200):
            positives.add(i)
    correct, wrong = set(), 0
    for lc in onto_prior:
        T_true = geo.inv(gt_prior.pose(own[lc.target_id].stamp_ns)) @ gt.pose(lc.source_stamp_ns)
        e_m, e_deg = relative_pose_error(lc.T_target_source, T_true)
        if e_m <= cfg.online.tolerance_m and e_deg <= cfg.online.tolerance_deg:
            correct.add(lc.source_id)
        else:
            wrong += 1
    with BagReader(out) as rd:
        path = M.trajectory_from_path(next(m.msg for m in rd.messages(["/slam/path"])))
    with BagReader(mission) as rd:
        dr = [(M.stamp_ns(m.msg.header.stamp), M.T_from_pose_msg(m.msg.pose.pose)) for m in rd.messages(["/dr/odom"])]
    dr_stamps = np.array([s for s, _ in dr])
    k = np.searchsorted(dr_stamps, path.stamps_ns).clip(0, len(dr) - 1)
    keep = dr_stamps[k] == path.stamps_ns  # the path's DR-sampled poses
    G = gt.at(path.stamps_ns[keep])
    return {"positives": len(positives), "recall": len(correct & positives) / max(len(positives), 1),
            "wrong": wrong, "ate_dr_m": ate(np.array([dr[i][1] for i in k[keep]]), G, anchor="none").rms_m,
            "ate_corrected_m": ate(path.poses[keep], G, anchor="none").rms_m}
