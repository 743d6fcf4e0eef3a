"""Repeat survey: the prior mission's terrain (bit-identical), fresh noise, shifted lines, later start, DR
start error."""
import dataclasses
import json
import math

import numpy as np
import pytest

from bathy_lc_ros.config.base import ConfigError, from_dict, validate
from bathy_lc_ros.config.sim import RepeatConfig, SimConfig
from bathy_lc_ros.sim.mission import sidecar_paths, simulate_mission
from bathy_lc_ros.sim.presets import apply_overrides, get_preset

MINI = {"survey": {"num_lines": 2, "line_length_m": 250.0}, "mbes": {"num_beams": 64}}
DAY_NS = 86400 * 10**9


def repeat_of(cfg, **kw):
    return dataclasses.replace(cfg, repeat=RepeatConfig(**kw))


@pytest.fixture(scope="module")
def cfg():
    return apply_overrides(get_preset("tiny"), MINI)


@pytest.fixture(scope="module")
def prior(cfg):
    return simulate_mission(cfg, 0)


@pytest.fixture(scope="module")
def same_seed(cfg):
    """Repeat of seed 0 with seed 0 itself: only the repeat stream differs."""
    return simulate_mission(repeat_of(cfg, of_seed=0, line_offset_m=40.0), 0)


def _left(cfg):
    psi = math.radians(cfg.survey.line_heading_deg)
    return np.array([-math.sin(psi), math.cos(psi)])


@pytest.mark.parametrize("seed", [0, 3])
def test_repeat_has_the_prior_terrain(cfg, prior, same_seed, seed):
    m = same_seed if seed == 0 else simulate_mission(repeat_of(cfg, of_seed=0, line_offset_m=-60.0), seed)
    assert m.terrain.extent == prior.terrain.extent
    assert np.array_equal(m.terrain.heights, prior.terrain.heights)
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = prior.terrain.extent
    x, y = rng.uniform(x0, x1, 500), rng.uniform(y0, y1, 500)
    assert np.array_equal(m.terrain.height(x, y), prior.terrain.height(x, y))
    other = simulate_mission(cfg, 1)  # a plain other seed: other terrain
    assert not np.array_equal(other.terrain.heights[:50, :50], prior.terrain.heights[:50, :50])


def test_repeat_track_is_the_prior_plan_shifted_with_fresh_noise_and_later(cfg, prior, same_seed):
    m = same_seed
    off = 40.0 * _left(cfg)
    np.testing.assert_allclose(m.gt.poses[0, :2, 3], off, atol=1e-9)  # the prior starts at (0, 0)
    np.testing.assert_allclose(prior.gt.poses[0, :2, 3], 0.0, atol=1e-12)
    # Same plan, shifted: the same horizontal track at every odometry time, lines parallel.
    assert len(m.gt) == len(prior.gt)
    np.testing.assert_allclose(m.gt.poses[:, :2, 3] - prior.gt.poses[:, :2, 3], np.broadcast_to(off, (len(m.gt), 2)),
                               atol=1e-6)
    for a, b in zip(m.plan.path.segments, prior.plan.path.segments):
        assert a.heading == b.heading and a.length == b.length and a.line_id == b.line_id
    np.testing.assert_allclose(m.plan.rect[0], off)
    # Fresh motion / DR / MBES noise although seed == of_seed.
    dr_err, dr_err0 = (x.dr.poses[:, :3, 3] - x.gt.poses[:, :3, 3] for x in (m, prior))
    assert not np.allclose(dr_err, dr_err0, atol=1e-3)
    assert not np.allclose(m.gt.poses[:, :3, :3], prior.gt.poses[:, :3, :3])  # other roll/pitch/yaw phases
    # No start error asked: DR starts at the true start. Starts 30 days (default) after the prior.
    np.testing.assert_allclose(m.dr.poses[0, :3, 3], m.gt.poses[0, :3, 3], atol=1e-12)
    assert m.gt.stamps_ns[0] - prior.gt.stamps_ns[0] == 30 * DAY_NS
    assert m.ping_stamps_ns[0] > prior.ping_stamps_ns[-1] + 29 * DAY_NS
    r = m.metadata["repeat"]
    assert r["of_seed"] == 0 and r["prior_preset"] == "tiny" and r["delay_days"] == 30.0
    np.testing.assert_allclose(r["line_offset_xy_m"], off)
    assert "repeat" not in prior.metadata and prior.metadata["config"]["repeat"]["of_seed"] == -1


def test_dr_start_error(cfg, prior):
    E, H = 150.0, -75.0
    m = simulate_mission(repeat_of(cfg, of_seed=0, start_error_m=E, start_error_heading_deg=H, delay_days=2.5), 4)
    d = m.dr.poses[0, :3, 3] - m.gt.poses[0, :3, 3]
    np.testing.assert_allclose(d, [E * math.cos(math.radians(H)), E * math.sin(math.radians(H)), 0.0], atol=1e-6)
    np.testing.assert_allclose(m.gt.poses[0, :2, 3], 0.0, atol=1e-12)  # no line offset: the prior's start
    np.testing.assert_allclose(m.metadata["repeat"]["start_error_xy_m"], d[:2], atol=1e-9)
    assert m.metadata["dr_drift"]["max_position_error_m"] >= E - 50.0
    assert m.gt.stamps_ns[0] - prior.gt.stamps_ns[0] == int(2.5 * DAY_NS)


def test_repeat_config_errors(cfg):
    with pytest.raises(ConfigError, match="repeat.line_offset_m.*terrain.margin_m"):
        validate(repeat_of(cfg, of_seed=0, line_offset_m=cfg.terrain.margin_m + 1.0))
    with pytest.raises(ConfigError, match="repeat.start_error_m.*of_seed"):
        validate(repeat_of(cfg, start_error_m=10.0))
    with pytest.raises(ConfigError, match="repeat.of_seed"):
        apply_overrides(cfg, {"repeat": {"of_seed": -2}})
    validate(repeat_of(cfg, of_seed=0, line_offset_m=-cfg.terrain.margin_m))  # at the margin: fine


def test_cli_repeat_round_trip_and_flag_errors(tmp_path, capsys):
    from bathy_lc_ros.cli import main

    out = tmp_path / "rep"
    rc = main(["simulate", "--preset", "tiny", "--seed", "3", "--repeat-of", "0", "--line-offset", "40",
               "--start-error-m", "150", "--output", str(out), "--no-progress", "--no-figure"])
    assert rc == 0 and "repeat of seed 0" in capsys.readouterr().out
    assert (out / "metadata.yaml").exists()
    md = json.loads(sidecar_paths(out)[0].read_text())
    r = md["repeat"]
    assert md["seed"] == 3 and r["of_seed"] == 0 and r["prior_preset"] == "tiny"
    assert r["line_offset_m"] == 40.0 and r["start_error_m"] == 150.0 and r["delay_days"] == 30.0
    np.testing.assert_allclose(r["start_error_xy_m"], [150 * math.cos(math.radians(30)), 75.0], atol=1e-9)
    # Reproducible from the sidecar: its config is the repeat's.
    assert from_dict(SimConfig, md["config"]) == repeat_of(get_preset("tiny"), of_seed=0, line_offset_m=40.0,
                                                           start_error_m=150.0)
    assert main(["simulate", "--preset", "tiny", "--line-offset", "40", "--output", str(tmp_path / "b2")]) == 2
    err = capsys.readouterr().err
    assert "--line-offset" in err and "--repeat-of" in err
    assert main(["simulate", "--preset", "tiny", "--repeat-of", "0", "--line-offset", "500",
                 "--output", str(tmp_path / "b3")]) == 2
    assert "repeat.line_offset_m" in capsys.readouterr().err
    assert not (tmp_path / "b2").exists() and not (tmp_path / "b3").exists()
