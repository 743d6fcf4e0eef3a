"""`bathy-lc train` end to end on two tiny randomised missions, one held out; then the report and the comparison
of weights against the run's pairs (learning/report.py, learning/compare.py) agree with the run's own history."""
import json

import pytest
import yaml

from bathy_lc_ros.cli import main as cli_main
from bathy_lc_ros.learning.compare import compare
from bathy_lc_ros.learning.report import run_report

N = 256
CONFIG = {
    "missions": ["tiny:1301:fractal,ridges"],
    "heldout_missions": ["tiny:1302:plain,fractal:0.05"],
    "randomize": {"enabled": True, "depth_m": [60.0, 400.0], "num_beams": [64, 96]},
    "learning": {
        "model": {"num_points": N, "num_keypoints": 48, "chi_nsample": 32, "nsample": 16},
        "data": {"cloud_radius_m": 50.0, "points_per_cloud": N, "presample_points": 512, "min_raw_points": N,
                 "num_clouds_train": 30, "num_clouds_val": 12, "max_pairs_train": 6, "max_pairs_val": 3,
                 "iou_cell_m": 4.0},
        "train": {"epochs": 1, "batch_size": 2, "triplets_per_pair": 16, "max_val_pairs": 3, "lr": 3e-3},
    },
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("train")
    (tmp / "cfg.yaml").write_text(yaml.safe_dump(CONFIG))
    assert cli_main(["train", "--config", str(tmp / "cfg.yaml"), "--output", str(tmp / "run")]) == 0
    return tmp / "run"


def test_train_command_records_heldout_and_randomised_missions(run_dir):
    summary = json.loads((run_dir / "run_summary.json").read_text())
    assert [m["mission"] for m in summary["missions"]] == CONFIG["missions"] + CONFIG["heldout_missions"]
    assert summary["missions"][1]["heldout_pairs"] > 0
    hist = json.loads((run_dir / "history.json").read_text())
    assert [e["epoch"] for e in hist["epochs"]] == [0, 1]
    assert all(set(e["heldout"]) == set(CONFIG["heldout_missions"]) for e in hist["epochs"])
    text = run_report(run_dir)
    assert "held out: tiny" in text and "| 1 |" in text


def test_compare_reproduces_the_run_epochs(run_dir):
    hist = json.loads((run_dir / "history.json").read_text())
    last = hist["epochs"][-1]
    res = compare(run_dir, [str(run_dir / "final.safetensors")])[str(run_dir / "final.safetensors")]
    assert res["sets"]["validation"]["precision"] == pytest.approx(last["precision"], abs=1e-9)
    spec = CONFIG["heldout_missions"][0]
    assert res["sets"][spec]["precision"] == pytest.approx(last["heldout"][spec]["precision"], abs=1e-9)
    assert res["heldout_by_family"]["tiny"] == pytest.approx(last["heldout"][spec]["precision"], abs=1e-9)
