"""Output safety (io/outputs.py and the commands that write): `--overwrite` replaces only what this tool wrote,
outputs appear under their final name only when complete, concurrent runs cannot corrupt one another, and
unwritable paths fail before any work starts, as one clear line."""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from bathy_lc_ros.io.bags import BagReader
from bathy_lc_ros.io.outputs import MARKER, OutputError, StagedOutput, read_marker
from helpers.missions import two_lines

ROOT = Path(__file__).resolve().parents[1]
FAST = {"submaps": {"num_points": 1024, "presample_points": 2048, "min_points": 1500, "downsample": "random"}}


def tree(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` with its content (to prove nothing changed)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------------------ StagedOutput unit
def write_report(stage: StagedOutput, text: str) -> None:
    (stage.work_path / "summary.json").write_text(text)
    (stage.work_path / "figs").mkdir()
    (stage.work_path / "figs" / "a.png").write_bytes(b"png")


def test_output_appears_only_when_committed_and_replaces_only_our_own(tmp_path):
    out = tmp_path / "report"
    stage = StagedOutput(out, "report", create=True)
    write_report(stage, "1")
    assert not out.exists()  # nothing under the final name while it is being written
    stage.commit()
    assert (out / "summary.json").read_text() == "1" and read_marker(out)["kind"] == "report"
    assert sorted(read_marker(out)["files"]) == ["figs/", "figs/a.png", "summary.json"]
    with pytest.raises(OutputError, match="already exists"):
        StagedOutput(out, "report", create=True)
    with StagedOutput(out, "report", create=True, overwrite=True) as stage:
        write_report(stage, "2")
    assert (out / "summary.json").read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # no lock, stage or old copy left behind
    with pytest.raises(OutputError, match="as a 'report', not a 'bag'"):
        StagedOutput(out, "bag", overwrite=True)


def test_overwrite_refuses_what_this_tool_did_not_write(tmp_path):
    user = tmp_path / "survey"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    (tmp_path / "file").write_text("mine too")
    before = tree(tmp_path)
    with pytest.raises(OutputError, match="holds no bathy-lc marker"):
        StagedOutput(user, "bag", overwrite=True)
    with pytest.raises(OutputError, match="not a folder this tool wrote"):
        StagedOutput(tmp_path / "file", "bag", overwrite=True)
    ours = tmp_path / "ours"
    with StagedOutput(ours, "report", create=True) as stage:
        write_report(stage, "1")
    (ours / "figs" / "keep.txt").write_text("a user's file put inside our output")
    with pytest.raises(OutputError, match=r"holds files this tool did not write \(figs/keep.txt\)"):
        StagedOutput(ours, "report", create=True, overwrite=True)
    assert (ours / "figs" / "keep.txt").read_text().startswith("a user's")
    assert {k: v for k, v in tree(tmp_path).items() if not k.startswith("ours/")} == before


def test_output_may_not_be_contain_or_lie_inside_an_input(tmp_path):
    bag = tmp_path / "survey" / "mission"
    bag.mkdir(parents=True)
    (bag / "metadata.yaml").write_text("x")
    for out, word in ((bag, "is the input"), (tmp_path / "survey", "contains the input"),
                      (tmp_path, "contains the input"), (bag / "out", "lies inside the input")):
        with pytest.raises(OutputError, match=word):
            StagedOutput(out, "bag", overwrite=True, inputs=[bag])
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "survey")
    with pytest.raises(OutputError, match="contains the input"):  # through a symlink too
        StagedOutput(link, "bag", overwrite=True, inputs=[bag])


def test_a_failed_run_leaves_the_previous_output_untouched(tmp_path):
    out = tmp_path / "report"
    with StagedOutput(out, "report", create=True) as stage:
        write_report(stage, "good")
    with pytest.raises(RuntimeError, match="crash"):
        with StagedOutput(out, "report", create=True, overwrite=True) as stage:
            write_report(stage, "half")
            raise RuntimeError("crash")
    assert (out / "summary.json").read_text() == "good"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_a_second_writer_is_refused_and_stale_partials_are_cleaned(tmp_path):
    out = tmp_path / "bag"
    first = StagedOutput(out, "bag")
    with pytest.raises(OutputError, match="another bathy-lc run is writing .*pid"):
        StagedOutput(out, "bag", overwrite=True)
    first.work_path.mkdir()
    os.close(first._lock.fd)  # the run dies (SIGKILL) without cleaning up: its lock goes, its partial stays
    first._lock.fd = None
    stale = first.stage
    assert stale.is_dir()
    with StagedOutput(out, "bag", create=True) as second:
        (second.work_path / "metadata.yaml").write_text("x")
    assert not stale.exists() and (out / "metadata.yaml").is_file()


def test_unwritable_parent_is_a_clear_error(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    real_open = os.open

    def read_only_open(path, *a, **kw):
        if str(path).startswith(str(ro)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, *a, **kw)

    monkeypatch.setattr(os, "open", read_only_open)
    with pytest.raises(OutputError, match="cannot write in .*ro: Read-only file system"):
        StagedOutput(ro / "out", "bag")


# -------------------------------------------------------------------------------------------------- commands
@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("output_safety")
    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.learning.weights import save_weights

    torch.manual_seed(0)
    weights = save_weights(BathyNet(ModelConfig(num_points=1024, num_keypoints=128)), d / "w.safetensors")
    (d / "cfg.yaml").write_text(yaml.safe_dump(FAST))
    return {"dir": d, "weights": weights, "config": d / "cfg.yaml", "bag": two_lines(tmp_path_factory)}


def process_argv(setup, bag, out, *extra):
    return ["process", str(bag), "--output", str(out), "--weights", str(setup["weights"]), "--config",
            str(setup["config"]), "--no-progress", *extra]


def run_main(capsys, argv) -> tuple[int, str]:
    from bathy_lc_ros.cli import main

    rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, [ln for ln in err.splitlines() if ln.strip()][-1] if err.strip() else ""


def test_process_overwrite_never_deletes_the_input_or_a_users_folder(setup, tmp_path, capsys):
    import shutil

    survey = tmp_path / "survey"
    bag = shutil.copytree(setup["bag"], survey / "mission")
    (survey / "notes.txt").write_text("field notes")
    user = tmp_path / "results"
    user.mkdir()
    (user / "thesis.tex").write_text("months of work")
    before = tree(tmp_path)
    for out, word in ((survey, "contains the input"), (bag, "is the input"), (user, "holds no bathy-lc marker"),
                      (survey / "notes.txt", "not a folder this tool wrote")):
        rc, line = run_main(capsys, process_argv(setup, bag, out, "--overwrite"))
        assert rc == 2 and line.startswith("bathy-lc process: error: ") and word in line, line
    rc, line = run_main(capsys, process_argv(setup, bag, tmp_path / "out", "--report", str(tmp_path / "out" / "r")))
    assert rc == 2 and "overlap" in line, line
    assert tree(tmp_path) == before


def test_process_output_is_complete_replaced_and_marked(setup, tmp_path, capsys):
    out, rep = tmp_path / "processed", tmp_path / "report"
    rc, _ = run_main(capsys, process_argv(setup, setup["bag"], out, "--report", str(rep)))
    assert rc == 0
    assert read_marker(out)["kind"] == "bag" and read_marker(rep)["kind"] == "report"
    first = json.loads((rep / "summary.json").read_text())
    with BagReader(out) as r:
        assert r.message_count("/submaps") == first["submaps"] > 0
    rc, line = run_main(capsys, process_argv(setup, setup["bag"], out))
    assert rc == 2 and "already exists" in line
    rc, _ = run_main(capsys, process_argv(setup, setup["bag"], out, "--report", str(rep), "--overwrite"))
    assert rc == 0 and sorted(p.name for p in tmp_path.iterdir()) == ["processed", "report"]
    assert next(out.glob("*.mcap")).name == "processed.mcap"  # the data file is named for the final folder


def test_two_concurrent_runs_leave_one_valid_bag_or_a_clear_error(setup, tmp_path):
    out = tmp_path / "processed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "bathy_lc_ros.cli", *process_argv(setup, setup["bag"], out, "--overwrite")]
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    runs = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    assert all("Traceback" not in err for _, err in runs), runs
    assert sorted(rc for rc, _ in runs) in ([0, 0], [0, 2]), runs
    for rc, err in runs:
        if rc == 2:
            assert "another bathy-lc run is writing" in err.strip().splitlines()[-1]
    with BagReader(out) as r:  # one complete bag: the metadata's counts are the data's
        n = r.message_count("/submaps")
        assert n > 0 and sum(1 for _ in r.messages(["/submaps"])) == n
    assert sorted(p.name for p in tmp_path.iterdir()) == ["processed"]


def test_read_only_output_fails_before_any_work(setup, tmp_path, capsys, monkeypatch):
    import bathy_lc_ros.pipeline.offline as pipeline

    ro = tmp_path / "ro"
    ro.mkdir()
    real_open = os.open

    def read_only_open(path, *a, **kw):
        if str(path).startswith(str(ro)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, *a, **kw)

    def must_not_run(*a, **kw):
        raise AssertionError("the pipeline started although the output cannot be written")

    monkeypatch.setattr(os, "open", read_only_open)
    monkeypatch.setattr(pipeline.OfflinePipeline, "run", must_not_run)
    for argv in (process_argv(setup, setup["bag"], ro / "out"),
                 process_argv(setup, setup["bag"], tmp_path / "out", "--report", str(ro / "report"))):
        t0 = time.perf_counter()
        rc, line = run_main(capsys, argv)
        assert rc == 2 and "Read-only file system" in line and time.perf_counter() - t0 < 5, line
    assert not (tmp_path / "out").exists()


def test_simulate_and_evaluate_follow_the_same_rules(setup, tmp_path, capsys):
    user = tmp_path / "data"
    user.mkdir()
    (user / "survey.xyz").write_text("1 2 3\n")
    rc, line = run_main(capsys, ["simulate", "--preset", "tiny", "--output", str(user), "--overwrite",
                                 "--no-progress"])
    assert rc == 2 and "holds no bathy-lc marker" in line and (user / "survey.xyz").is_file()
    rc, line = run_main(capsys, ["evaluate", str(setup["bag"]), "--report", str(setup["bag"].parent),
                                 "--overwrite", "--weights", str(setup["weights"]), "--no-progress"])
    assert rc == 2 and "contains the input" in line, line
    assert (setup["bag"] / "metadata.yaml").is_file()


def test_os_errors_are_one_line_user_errors(setup, tmp_path, capsys):
    argv = process_argv(setup, setup["bag"], tmp_path / "out")
    argv[argv.index("--config") + 1] = str(tmp_path)  # a folder where a YAML file is expected: IsADirectoryError
    rc, line = run_main(capsys, argv)
    assert rc == 2 and line.startswith("bathy-lc process: error: ") and str(tmp_path) in line, line
