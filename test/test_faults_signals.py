"""Interrupting `bathy-lc process` (SIGINT, SIGTERM) at seeded random points leaves a readable output bag.

The contract (pipeline/offline.py, commands/process.py): on SIGINT / SIGTERM the run stops, writes the results found so
far (every closure already emitted, the submaps, the corrected path) and closes the bag; exit code 130, no
traceback.

To get closures deterministically without trained weights, the subprocess runs the real CLI
(``bathy_lc_ros.cli.main``) with the network replaced by a geometric oracle (``ORACLE`` below: keypoints on a
fixed odom-frame grid, one random descriptor per grid cell). The oracle prints ``EMBED <id>`` when the detector
embeds submap <id>; by then every closure whose source id is < <id> has been written to the bag. The signal is
sent a seeded random delay (up to 0.15 s) after a seeded random ``EMBED n`` line, and the interrupted bag must
hold at least the full run's closures with source id < n, and nothing but a prefix of the full run's closures.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader
from helpers.missions import two_lines

ROOT = Path(__file__).resolve().parents[1]

ORACLE = r'''
import sys

import numpy as np
from scipy.spatial import cKDTree

import bathy_lc_ros.pipeline.offline as pipeline
from bathy_lc_ros.types import SubmapFeatures

CELL, RADIUS, WIDTH = 8.0, 70.0, 16


class Oracle:
    def __call__(self, s):
        print(f"EMBED {s.id}", flush=True)
        T = np.asarray(s.T_odom_submap, dtype=float)
        odom = np.asarray(s.points, dtype=float) @ T[:3, :3].T + T[:3, 3]
        c = T[:2, 3]
        lo, hi = np.floor((c - RADIUS) / CELL).astype(int), np.ceil((c + RADIUS) / CELL).astype(int)
        ij = np.stack(np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij"),
                      -1).reshape(-1, 2)
        xy = (ij + 0.5) * CELL
        keep = np.hypot(*(xy - c).T) <= RADIUS
        ij, xy = ij[keep], xy[keep]
        d, near = cKDTree(odom[:, :2]).query(xy)
        ok = d < 3.0
        ij, xy, z = ij[ok], xy[ok], odom[near[ok], 2]
        kp = (np.column_stack([xy, z]) - T[:3, 3]) @ T[:3, :3]
        desc = np.stack([np.random.default_rng([int(i) + 2**20, int(j) + 2**20]).normal(size=WIDTH) for i, j in ij])
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        return SubmapFeatures(kp.astype(np.float32), np.ones(len(kp), np.float32), desc.astype(np.float32))


pipeline.default_embedder = lambda cfg: Oracle()
from bathy_lc_ros.cli import main  # noqa: E402

sys.exit(main(sys.argv[1:]))
'''

CONFIG = {  # small fast submaps; the detection values the oracle's closures rely on are pinned (not defaults)
    "submaps": {"num_points": 2048, "presample_points": 4096, "min_points": 2048, "downsample": "random"},
    # the oracle is injected in this process, and its EMBED line must mark where the pipeline is: embed in line
    "embedding": {"worker": "none"},
    "detection": {
        "matching": {"weight_quantile": 0.7, "descriptor_threshold": 0.1, "depth_gate_m": 2.0, "min_matches": 3,
                     "keep_multiple": False, "cross_check": True},
        "registration": {"ransac_iterations": 200, "ransac_inlier_threshold_m": 3.0, "max_iterations": 30},
        "consistency": {"require_improvement": False},
    },
}


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [e.get("PYTHONPATH")])])
    e["PYTHONUNBUFFERED"] = "1"
    return e


def mission_bag(tmp_path_factory) -> Path:
    """2 x 300 m lines + a crossing line (tiny preset, cut down), cached for the session."""
    return two_lines(tmp_path_factory)


def read_output(bag: Path) -> dict:
    with BagReader(bag) as r:
        topics = r.topics
        lcs = [M.loop_closure_from_msg(m.msg) for m in r.messages(["/loop_closures"])] \
            if "/loop_closures" in topics else []
        ids = [int(m.msg.id) for m in r.messages(["/submaps"])] if "/submaps" in topics else []
        n_path = r.message_count("/slam/path")
    return {"closures": lcs, "submap_ids": ids, "paths": n_path}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One full run and one interrupted run per signal, all started together (they are independent)."""
    bag = mission_bag(tmp_path_factory)
    work = tmp_path_factory.mktemp("signals")
    (work / "driver.py").write_text(ORACLE)
    (work / "cfg.yaml").write_text(yaml.safe_dump(CONFIG))
    # seeded random points: a submap (after the first closures, before the end) and a delay after its EMBED line,
    # so the signal lands anywhere in that submap's processing (embedding, matching, GICP, bag writes, ...)
    rngs = {name: random.Random(f"{name}-0") for name in ("SIGINT", "SIGTERM")}
    targets = {name: r.randint(18, 24) for name, r in rngs.items()}
    delays = {name: r.uniform(0.0, 0.15) for name, r in rngs.items()}

    def start(name):
        cmd = [sys.executable, str(work / "driver.py"), "process", str(bag), "--output", str(work / name),
               "--config", str(work / "cfg.yaml"), "--report", str(work / f"{name}_report"), "--no-progress"]
        # default SIGINT in the child even when this run inherited it ignored (a background job, nohup)
        return subprocess.Popen(cmd, cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    procs = {name: start(name) for name in ("full", *targets)}
    out = {}

    def watch(name):  # one thread per interrupted run: signal it as soon as its target line appears
        p, sig, target, seen = procs[name], getattr(signal, name), targets[name], []
        for line in p.stdout:  # the oracle flushes each line
            seen.append(line)
            if line.strip() == f"EMBED {target}":
                time.sleep(delays[name])
                p.send_signal(sig)
                break
        rest, err = p.communicate(timeout=240)
        out[name] = {"rc": p.returncode, "stdout": "".join(seen) + rest, "stderr": err, "target": target}

    threads = [threading.Thread(target=watch, args=(name,), daemon=True) for name in targets]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    for name, p in procs.items():
        if p.poll() is None and name != "full":
            p.kill()
    assert set(out) == set(targets), "an interrupted run did not finish"
    so, se = procs["full"].communicate(timeout=300)
    out["full"] = {"rc": procs["full"].returncode, "stdout": so, "stderr": se}
    for name in out:
        out[name]["bag"] = work / name
        out[name]["report"] = work / f"{name}_report" / "summary.json"
    return out


def test_full_run_finds_closures(runs):
    full = runs["full"]
    assert full["rc"] == 0, full["stderr"][-2000:]
    assert "Traceback" not in full["stderr"]
    res = read_output(full["bag"])
    assert len(res["closures"]) >= 3, "the oracle mission should give several closures"
    assert res["paths"] == 1
    assert json.loads(full["report"].read_text())["closures_accepted"] == len(res["closures"])


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_interrupted_bag_holds_every_closure_emitted_before_the_signal(runs, name):
    run, full = runs[name], read_output(runs["full"]["bag"])
    target = run["target"]
    assert run["rc"] == 130, f"exit {run['rc']}; stderr: {run['stderr'][-2000:]}"
    assert "Traceback" not in run["stderr"], run["stderr"][-3000:]
    assert "interrupted" in run["stderr"].lower()
    got = read_output(run["bag"])  # opens: the bag was closed properly
    # submaps: a prefix of the full run's, at least up to the one being embedded at the signal
    assert got["submap_ids"] == full["submap_ids"][: len(got["submap_ids"])]
    assert len(got["submap_ids"]) >= target + 1
    assert len(got["submap_ids"]) < len(full["submap_ids"]), "the signal came too late to test anything"
    # closures: a prefix of the full run's ...
    k = len(got["closures"])
    assert k <= len(full["closures"])
    for a, b in zip(got["closures"], full["closures"][:k]):
        assert (a.source_id, a.target_id, a.num_matches) == (b.source_id, b.target_id, b.num_matches)
        np.testing.assert_allclose(a.T_target_source, b.T_target_source, atol=1e-9)
    # ... holding every closure emitted before the signal
    before = [lc for lc in full["closures"] if lc.source_id < target]
    assert k >= len(before) > 0, f"{k} closures in the bag, {len(before)} emitted before EMBED {target}"
    # the results found so far were finished: path written, report says interrupted
    assert got["paths"] == 1
    summary = json.loads(run["report"].read_text())
    assert summary["interrupted"] is True and summary["closures_accepted"] == k
