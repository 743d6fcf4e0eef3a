"""The families report (evaluation/families.py) without simulating: table rows per method with the recall next to
its registrable ceiling, and a clear error for an unknown method."""
import pytest

from bathy_lc_ros.evaluation.families import COLUMNS, family_table, main


def row(method, kept, correct, recall, registrable, recall_reg):
    return {"preset": "flat", "seed": 0, "method": method, "submaps": 208, "sources_with_overlap": 32,
            "registrable": registrable, "recall_registrable": recall_reg, "published": kept,
            "published_correct": correct, "kept": kept, "kept_correct": correct, "gross_kept": 0,
            "recall_kept": recall, "nees_kept": [1.0, 3.0], "ate_dr_m": 12.7, "ate_corrected_m": 12.1,
            "worse_than_dr": False, "rejected": {"ambiguous": 5, "not_best": 9, "degenerate": 7}}


def test_table_has_one_row_per_method_with_the_ceiling():
    lines = family_table([row("ours", 3, 3, 3 / 32, 19, 3 / 19), row("dr_gicp", 2, 2, 2 / 32, 19, 2 / 19)]).splitlines()
    assert lines[0].count("|") == len(COLUMNS) + 1 and len(lines) == 4
    ours, drg = (line.split("|")[1:-1] for line in lines[2:])
    assert [c.strip() for c in ours[:5]] == ["ours", "0", "208", "32", "19"]
    assert ours[8].strip() == "0.09 (0.16)" and drg[8].strip() == "0.06 (0.11)"
    assert "not_best" not in ours[-1] and ours[-1].strip() == "degenerate 7, ambiguous 5"


def test_unknown_method_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--methods", "ours,nope", "--report", str(tmp_path / "r")])
    assert "--methods: nope: choose from ours, dr_gicp, pss" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_sim_config_reaches_every_mission_and_bad_keys_stop_before_any_work(tmp_path, capsys):
    from bathy_lc_ros.evaluation.families import simulate_one
    from bathy_lc_ros.sim.mission import load_sidecar

    short = {"survey": {"num_lines": 2}}
    _, base, _ = simulate_one("tiny", 0, tmp_path, short)
    bag, worse, _ = simulate_one("tiny", 1, tmp_path, {**short, "dr": {"heading_bias_deg": 3.0}})
    assert load_sidecar(bag)["config"]["dr"]["heading_bias_deg"] == 3.0
    assert load_sidecar(bag)["config"]["survey"]["num_lines"] == 2
    assert worse["dr_drift"]["max_position_error_m"] > 2 * base["dr_drift"]["max_position_error_m"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("dr:\n  heading_bias: 3.0\n")
    with pytest.raises(SystemExit):
        main(["--presets", "tiny", "--sim-config", str(bad), "--report", str(tmp_path / "r")])
    assert "heading_bias" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
