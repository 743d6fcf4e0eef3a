"""Unusable and odd mission bags through `bathy-lc process`: a clear one-line error and a non-zero exit where the
input is unusable, a clean "no closures" result (exit 0) where it is merely uneventful; never a traceback.

The cases named in the input contract run as real subprocesses (``python -m bathy_lc_ros.cli process ...``,
started together); a few more run in-process through ``cli.main`` (same code path, cheaper). Inputs are cut from a
small simulated mission (2 x 300 m lines + a crossing line, 2 Hz odometry) and a random-init network with 1024
input points, so nothing depends on trained weights.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader, BagWriter
from helpers.missions import rewritten_copy, simulated_bag
from helpers.missions import two_lines as two_lines_mission

ROOT = Path(__file__).resolve().parents[1]
FAST = {"submaps": {"num_points": 1024, "presample_points": 2048, "min_points": 1500, "downsample": "random"}}
PC2, ODOM = "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry"


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [e.get("PYTHONPATH")])])
    return e


def two_lines(tmp_path_factory, storage="mcap"):
    mcap = two_lines_mission(tmp_path_factory)
    if storage == "mcap":
        return mcap
    path = mcap.parent / "two_lines_revisit_sqlite3"
    if not (path / "metadata.yaml").is_file():  # the same messages in a sqlite3 bag
        with BagReader(mcap) as r, BagWriter(path, "sqlite3") as w:
            for topic, typ, stamp, raw in r.raw_messages():
                w.write_raw(topic, stamp, raw, typ)
    return path


def truncated_copy(src: Path, dst: Path, fraction: float) -> Path:
    shutil.copytree(src, dst)
    data = next(p for p in dst.iterdir() if p.suffix in (".mcap", ".db3"))
    raw = data.read_bytes()
    data.write_bytes(raw[: int(len(raw) * fraction)])
    return dst


def odometry_only(w: BagWriter, n=40):
    for i in range(n):
        s = 10**9 + i * 10**8
        w.write("/dr/odom", s, M.odometry(s, geo.make_T(t=[i, 0, 0])), ODOM)


def make_cases(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bag_cases")
    good, good_sql = two_lines(tmp_path_factory), two_lines(tmp_path_factory, "sqlite3")
    cases = {
        "truncated_mcap": truncated_copy(good, d / "truncated_mcap", 0.5),
        "truncated_sqlite3": truncated_copy(good_sql, d / "truncated_sqlite3", 0.5),
        "no_revisit": simulated_bag(tmp_path_factory, "one_line", 4, num_lines=1, line_length_m=400.0,
                                    num_revisit_lines=0),
    }
    with BagWriter(d / "missing_pings") as w:
        odometry_only(w)
    cases["missing_pings"] = d / "missing_pings"
    with BagWriter(d / "wrong_type") as w:
        odometry_only(w)
        w.write("/mbes/pings", 10**9, M.odometry(10**9, np.eye(4)), ODOM)
    cases["wrong_type"] = d / "wrong_type"
    with BagWriter(d / "zero_pings") as w:
        odometry_only(w)
        w.add_topic("/mbes/pings", PC2)
    cases["zero_pings"] = d / "zero_pings"

    def uint16_xyz(topic, msg):
        if topic == "/mbes/pings":
            for f in msg.fields:
                f.datatype = 4
    cases["all_pings_bad"] = rewritten_copy(good, d / "all_pings_bad", uint16_xyz)
    return cases


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("bag_inputs")
    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.learning.weights import save_weights

    torch.manual_seed(0)
    weights = save_weights(BathyNet(ModelConfig(num_points=1024, num_keypoints=128)), d / "w.safetensors")
    (d / "cfg.yaml").write_text(yaml.safe_dump(FAST))
    return {"dir": d, "weights": weights, "config": d / "cfg.yaml", "cases": make_cases(tmp_path_factory)}


def argv(setup, bag, name):
    return ["process", str(bag), "--output", str(setup["dir"] / f"out_{name}"), "--weights", str(setup["weights"]),
            "--config", str(setup["config"]), "--report", str(setup["dir"] / f"report_{name}"), "--no-progress"]


@pytest.fixture(scope="module")
def cli_runs(setup):
    """Every subprocess case, started at once; name -> CompletedProcess-like dict."""
    procs = {name: subprocess.Popen([sys.executable, "-m", "bathy_lc_ros.cli", *argv(setup, bag, name)], cwd=ROOT,
                                    env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, bag in setup["cases"].items()}
    out = {}
    for name, p in procs.items():
        so, se = p.communicate(timeout=300)
        out[name] = {"rc": p.returncode, "stdout": so, "stderr": se}
    return out


def error_line(run) -> str:
    """The run's error: the last stderr line; the whole stderr must be free of tracebacks."""
    assert "Traceback" not in run["stderr"], run["stderr"][-3000:]
    lines = [ln for ln in run["stderr"].splitlines() if ln.strip()]
    assert lines, "no error message on stderr"
    return lines[-1]


@pytest.mark.parametrize("name, pattern", [
    ("truncated_mcap", r"cannot read bag .*truncated_mcap|truncated"),
    ("truncated_sqlite3", r"cannot read bag .*truncated_sqlite3|malformed|truncated"),
    ("missing_pings", r"missing topic /mbes/pings \(has: /dr/odom\)"),
    ("wrong_type", r"topic /mbes/pings has type nav_msgs/msg/Odometry, expected sensor_msgs/msg/PointCloud2"),
    ("zero_pings", r"topic /mbes/pings has no messages \(zero pings\)"),
])
def test_unusable_bag_gives_one_line_error_and_nonzero_exit(cli_runs, name, pattern):
    import re

    run = cli_runs[name]
    line = error_line(run)
    assert run["rc"] == 2, (run["rc"], run["stderr"][-2000:])
    assert line.startswith("bathy-lc process: error: ") and re.search(pattern, line), line


def test_mission_without_revisit_is_a_clean_no_closure_result(cli_runs, setup):
    run = cli_runs["no_revisit"]
    assert run["rc"] == 0, run["stderr"][-2000:]
    assert "Traceback" not in run["stderr"]
    summary = json.loads((setup["dir"] / "report_no_revisit" / "summary.json").read_text())
    assert summary["submaps"] >= 3 and summary["closures_accepted"] == 0 and summary["pings_bad"] == 0
    with BagReader(setup["dir"] / "out_no_revisit") as r:
        assert r.message_count("/submaps") == summary["submaps"]
        assert r.message_count("/loop_closures") == 0
        assert r.message_count("/slam/path") == 1


def test_bag_whose_every_ping_is_bad_is_unusable(cli_runs):
    run = cli_runs["all_pings_bad"]
    line = error_line(run)
    assert run["rc"] != 0 and "/mbes/pings" in line, line


def test_bad_messages_do_not_flood_stderr(cli_runs):
    assert len(cli_runs["all_pings_bad"]["stderr"].splitlines()) < 60


# ------------------------------------------------------------------------------- in-process (same code path)
def run_main(capsys, args) -> tuple[int, str]:
    from bathy_lc_ros.cli import main

    rc = main(args)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


def test_more_unusable_inputs_in_process(setup, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("more_cases")
    good = two_lines(tmp_path_factory)
    footer = truncated_copy(good, d / "no_footer", 0.98)  # a recorder killed before writing the summary
    nometa = shutil.copytree(two_lines(tmp_path_factory, "sqlite3"), d / "no_metadata")
    (nometa / "metadata.yaml").unlink()
    (d / "empty_dir").mkdir()
    (d / "a_file").write_text("not a bag\n")

    def nan_dr(topic, msg):
        if topic == "/dr/odom":
            msg.pose.pose.orientation.w = float("nan")
    nan = rewritten_copy(good, d / "nan_dr", nan_dr)
    cases = [(footer, "cannot read bag"), (nometa, "cannot read bag"), (d / "empty_dir", "cannot read bag"),
             (d / "a_file", "cannot read bag"), (nan, "no usable DR odometry on /dr/odom"),
             (d / "does_not_exist", "input bag not found")]
    for bag, expect in cases:
        rc, err = run_main(capsys, argv(setup, bag, bag.name))
        last = [ln for ln in err.splitlines() if ln.strip()][-1]
        assert rc == 2 and last.startswith("bathy-lc process: error: ") and expect in last, (bag.name, last)


def test_a_sonar_too_sparse_for_min_points_is_told_how_dense_it_was(setup, tmp_path_factory, capsys):
    """No submap because no centre had submaps.min_points raw points: the error says the densest count, so the
    user knows how far to lower it (it must lie between 0 and the asked-for million)."""
    import re

    cfg = setup["dir"] / "sparse.yaml"
    cfg.write_text(yaml.safe_dump({"submaps": {**FAST["submaps"], "min_points": 1_000_000}}))
    args = argv(setup, two_lines(tmp_path_factory), "sparse")
    args[args.index("--config") + 1] = str(cfg)
    rc, err = run_main(capsys, args)
    last = [ln for ln in err.splitlines() if ln.strip()][-1]
    m = re.search(r"the densest had (\d+) points", last)
    assert rc == 2 and "never gave a submap" in last and m and 1500 < int(m.group(1)) < 1_000_000, last
