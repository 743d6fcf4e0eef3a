"""Domain randomisation of training missions: seeded, inside its ranges, and a mission that simulates."""
import math

import numpy as np
import pytest

from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.config.training_run import TrainingRunConfig
from bathy_lc_ros.sim.mission import simulate_mission
from bathy_lc_ros.sim.presets import get_preset, replace_section
from bathy_lc_ros.sim.randomize import RandomizationConfig, randomized


def test_same_seed_same_variant_and_variants_cover_the_ranges():
    base, rc = get_preset("demo"), RandomizationConfig()
    assert randomized(base, 7) == randomized(base, 7) != randomized(base, 8)
    vs = [randomized(base, s) for s in range(200)]
    depth = np.array([v.terrain.mean_depth_m for v in vs])
    alt = np.array([v.survey.altitude_m for v in vs])
    beams = np.array([v.mbes.num_beams for v in vs])
    swath = np.array([v.mbes.swath_deg for v in vs])
    assert rc.depth_m[0] <= depth.min() and depth.max() <= rc.depth_m[1]
    # log-uniform: about half the missions below the geometric mean of the range
    assert 0.35 < np.mean(depth < math.sqrt(rc.depth_m[0] * rc.depth_m[1])) < 0.65
    assert np.all(alt <= 0.7 * depth + 1e-9) and alt.max() <= rc.altitude_m[1]
    assert rc.num_beams[0] <= beams.min() < 160 and 480 < beams.max() <= rc.num_beams[1]
    assert rc.swath_deg[0] <= swath.min() and swath.max() <= rc.swath_deg[1]
    k = np.array([v.terrain.fractal_rms_m / base.terrain.fractal_rms_m for v in vs])
    assert rc.amplitude_scale[0] <= k.min() and k.max() <= rc.amplitude_scale[1]
    assert all(v.terrain.families == base.terrain.families for v in vs)  # the mix is the mission's, not drawn


def test_randomized_mission_simulates_at_its_depth():
    cfg = replace_section(get_preset("tiny"), survey=dict(num_lines=1, line_length_m=200.0, num_revisit_lines=0))
    v = randomized(cfg, 3, RandomizationConfig(depth_m=(300.0, 400.0), num_beams=(64, 64)))
    m = simulate_mission(v, 0)
    s = m.metadata["terrain"]["surveyed"]
    assert v.mbes.num_beams == 64 and max(len(p.points) for p in m.pings) <= 64
    assert s["depth_min_m"] - 30.0 < v.terrain.mean_depth_m < s["depth_max_m"] + 30.0
    alt = m.gt.poses[:, 2, 3] - m.terrain.height(m.gt.poses[:, 0, 3], m.gt.poses[:, 1, 3])
    assert abs(np.median(alt) - v.survey.altitude_m) < 2.0


def test_ranges_are_checked_and_training_config_takes_them():
    with pytest.raises(ConfigError, match="depth_m"):
        from_dict(RandomizationConfig, {"depth_m": [500.0, 100.0]})
    cfg = from_dict(TrainingRunConfig, {"heldout_missions": ["flat:3:plain"], "randomize": {"enabled": True}})
    assert cfg.randomize.enabled and cfg.heldout_missions == ("flat:3:plain",)
    with pytest.raises(ConfigError, match="heldout"):
        from_dict(TrainingRunConfig, {"heldout_missions": ["flat"]})


def test_a_randomized_preset_name_draws_its_variant_per_seed():
    """``PRESET+rand`` (evaluation on sensors and seabeds off the presets' grid): the preset's randomised variant for
    the mission's seed; a plain name stays the preset; an unknown base is named in the error."""
    from bathy_lc_ros.sim.presets import mission_preset
    assert mission_preset("low_relief", 4) == get_preset("low_relief")
    v = mission_preset("low_relief+rand", 4)
    assert v == randomized(get_preset("low_relief"), 4) != mission_preset("low_relief+rand", 5)
    assert v.terrain.families == get_preset("low_relief").terrain.families
    assert v.terrain.mean_depth_m != get_preset("low_relief").terrain.mean_depth_m
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        mission_preset("nope+rand", 0)


def test_a_draw_over_a_shoal_holds_its_depth_instead_of_surfacing():
    """Shallow seabed, steep regional slope, tall relief: following it at the drawn altitude would surface; the
    randomiser's depth envelope (survey.min_depth_m) holds the vehicle at that depth over the shoal instead."""
    import dataclasses
    cfg = replace_section(get_preset("tiny"), survey=dict(num_lines=2, line_length_m=300.0), mbes=dict(num_beams=64))
    rc = RandomizationConfig(depth_m=(50.0, 50.0), altitude_m=(34.0, 34.0), num_beams=(64, 64),
                             amplitude_scale=(1.5, 1.5), regional_slope_deg=(2.0, 2.0))
    v = randomized(cfg, 0, rc)
    assert v.survey.min_depth_m == rc.min_depth_m > 0
    with pytest.raises(ConfigError, match="above the sea surface"):
        simulate_mission(dataclasses.replace(v, survey=dataclasses.replace(v.survey, min_depth_m=0.0)), 0)
    m = simulate_mission(v, 0)
    z = m.gt.poses[:, 2, 3]
    alt = z - m.terrain.height(m.gt.poses[:, 0, 3], m.gt.poses[:, 1, 3])
    assert z.max() == pytest.approx(-rc.min_depth_m) and alt.min() >= v.survey.min_altitude_m
    assert m.metadata["terrain"]["lowered_m"] == 0.0  # flyable at the envelope: the seabed as drawn


def test_a_draw_too_shallow_even_for_the_envelope_is_lowered_not_unflyable():
    """20 m deep with a 3 deg slope: the seabed breaks the surface within the survey. Without
    survey.deepen_shoals that is an error; the randomiser's draw lowers the whole seabed by the shortfall, and the
    vehicle then keeps min_altitude_m everywhere, the relief (heights less their mean) unchanged."""
    import dataclasses
    cfg = replace_section(get_preset("tiny"), survey=dict(num_lines=2, line_length_m=300.0), mbes=dict(num_beams=64))
    rc = RandomizationConfig(depth_m=(20.0, 20.0), altitude_m=(30.0, 30.0), num_beams=(64, 64),
                             amplitude_scale=(1.0, 1.0), regional_slope_deg=(3.0, 3.0))
    v = randomized(cfg, 0, rc)
    assert v.survey.deepen_shoals
    with pytest.raises(ConfigError, match="too shallow to survey"):
        simulate_mission(dataclasses.replace(v, survey=dataclasses.replace(v.survey, deepen_shoals=False)), 0)
    m = simulate_mission(v, 0)
    pose_z = m.gt.poses[:, 2, 3]
    alt = pose_z - m.terrain.height(m.gt.poses[:, 0, 3], m.gt.poses[:, 1, 3])
    lowered = m.metadata["terrain"]["lowered_m"]
    assert lowered > 1.0 and alt.min() >= v.survey.min_altitude_m and pose_z.max() <= -rc.min_depth_m + 1e-6
    assert m.metadata["terrain"]["depth_mean_m"] == pytest.approx(v.terrain.mean_depth_m + lowered, abs=1.0)
