"""Seabed height fields: bilinear queries, terrain families, mixing, determinism, config checks (the hard-seabed
families and presets: test_sim_families.py)."""
import dataclasses

import numpy as np
import pytest

from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.config.sim import TERRAIN_FAMILIES, SimConfig, TerrainConfig
from bathy_lc_ros.sim.terrain import Terrain, generate_terrain

EXTENT = (0.0, 400.0, 0.0, 300.0)


def _terrain(families, weights=(), seed=0, **kw):
    cfg = TerrainConfig(families=tuple(families), weights=tuple(weights), **kw)
    return generate_terrain(cfg, EXTENT, np.random.default_rng(seed))


def test_bilinear_is_exact_on_a_plane_and_gradient_matches(rng):
    f = lambda x, y: -300.0 + 0.2 * x - 0.05 * y  # noqa: E731
    t = Terrain.from_function(f, (-50, 50, -40, 60), resolution=0.7)
    x, y = rng.uniform(-50, 50, 1000), rng.uniform(-40, 60, 1000)
    np.testing.assert_allclose(t.height(x, y), f(x, y), atol=1e-4)
    gx, gy = t.gradient(x, y)
    np.testing.assert_allclose(gx, 0.2, atol=1e-4)
    np.testing.assert_allclose(gy, -0.05, atol=1e-4)
    n = t.normal(x[:3], y[:3])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert t.contains(np.array([0.0, 60.1]), np.array([0.0, 0.0])).tolist() == [True, False]


def test_height_interpolates_grid_nodes_and_cell_centres():
    h = np.array([[0.0, 1.0], [2.0, 5.0]], dtype=np.float32)
    t = Terrain(h, x0=10.0, y0=20.0, resolution=2.0)
    assert t.extent == (10.0, 12.0, 20.0, 22.0)
    assert t.height(np.array([10.0, 12.0, 10.0, 12.0]), np.array([20.0, 20.0, 22.0, 22.0])).tolist() == [0, 1, 2, 5]
    assert float(t.height(np.array([11.0]), np.array([21.0]))[0]) == pytest.approx(2.0)
    # Outside: clamped to the edge.
    assert float(t.height(np.array([100.0]), np.array([100.0]))[0]) == pytest.approx(5.0)


@pytest.mark.parametrize("family", TERRAIN_FAMILIES)
def test_each_family_generates_a_finite_seabed_in_the_depth_range(family):
    t = _terrain([family], mean_depth_m=500.0)
    assert t.resolution <= 1.0 and t.heights.dtype == np.float32
    xmin, xmax, ymin, ymax = t.extent
    assert xmin <= 0 and xmax >= 400 and ymin <= 0 and ymax >= 300
    assert np.all(np.isfinite(t.heights))
    assert 200 < -t.heights.max() and -t.heights.min() < 1000
    assert t.info["families"] == {family: 1.0}


@pytest.mark.parametrize("depth", [10.0, 150.0, 6000.0])
def test_mean_depth_spans_shallow_shelf_to_abyssal_plain(depth):
    t = _terrain(["fractal", "sandwaves"], mean_depth_m=depth, fractal_rms_m=1.0, regional_slope_deg=0.0)
    assert -t.heights.mean() == pytest.approx(depth, abs=0.5)
    assert t.info["depth_mean_m"] == pytest.approx(depth, abs=0.5)


# Existing families, parameters and seeds must keep giving the same terrain (committed results and the presets
# depend on it). Compared on samples at float32 resolution, not a hash: the bits differ between CPUs
# (test/helpers/sim_reference.py; regenerate only for a deliberate change).
def test_existing_families_and_the_tiny_preset_terrain_are_the_same_as_before():
    from helpers.sim_reference import assert_matches, family_terrain, fingerprint, reference, tiny_terrain

    ref = reference()
    t = tiny_terrain()
    for k, a in (("heights", t.heights), ("backscatter", t.backscatter)):
        assert_matches(fingerprint(a), ref["tiny_terrain"][k], 1e-3, f"tiny {k}")
    for fam, want in ref["families"].items():
        f = family_terrain(fam)
        for k, a in (("heights", f.heights), ("backscatter", f.backscatter)):
            assert_matches(fingerprint(a), want[k], 1e-3, f"{fam} {k}")
    # New families spawn their streams after the old ones: mixing one in leaves the others' contribution as it was.
    a = _terrain(["fractal", "ridges"], seed=2, regional_slope_deg=0.0)
    b = _terrain(["fractal", "ridges", "trench", "pipeline"], [1.0, 1.0, 0.0, 0.0], seed=2, regional_slope_deg=0.0)
    np.testing.assert_array_equal(a.heights, b.heights)
    c = _terrain(["fractal", "ridges", "trench"], seed=2, regional_slope_deg=0.0, trench_levee_m=0.0)
    np.testing.assert_allclose(c.heights - a.heights, _terrain(["trench"], seed=2, regional_slope_deg=0.0,
                                                               trench_levee_m=0.0).heights + 600.0, atol=1e-4)


def test_family_amplitudes_follow_the_config():
    fr = _terrain(["fractal"], fractal_rms_m=5.0, regional_slope_deg=0.0)
    assert fr.heights.std() == pytest.approx(5.0, rel=0.05)
    plain = _terrain(["plain"], regional_slope_deg=0.0)
    assert plain.heights.std() < 0.3  # featureless hard case: decimetre micro-relief only
    # Weights scale a family: weight 0.5 halves the std.
    a = _terrain(["fractal"], [1.0], regional_slope_deg=0.0)
    b = _terrain(["fractal"], [0.5], regional_slope_deg=0.0)
    assert b.heights.std() == pytest.approx(0.5 * a.heights.std(), rel=1e-3)


def test_lineations_are_elongated_along_the_flow_direction():
    t = _terrain(["lineations"], lineation_direction_deg=0.0, regional_slope_deg=0.0)
    gy, gx = np.gradient(t.heights.astype(float), t.resolution)
    # Flow along x: ridges run along x, so the relief changes across the flow (y) far more than along it.
    assert np.abs(gy).mean() > 4 * np.abs(gx).mean()


def test_ploughmarks_are_furrows_with_berms():
    t = _terrain(["ploughmarks"], ploughmark_density_per_km2=30.0, regional_slope_deg=0.0, mean_depth_m=500.0)
    rel = t.heights + 500.0
    assert rel.min() < -2.0  # furrows cut down
    assert rel.max() > 0.5  # berms stand up
    assert np.mean(np.abs(rel) < 0.05) > 0.1  # undisturbed seabed between them


def test_boulders_and_ridges_add_relief():
    b = _terrain(["boulders"], regional_slope_deg=0.0, mean_depth_m=500.0, boulder_density_per_km2=5000.0)
    assert (b.heights + 500).max() > 1.0 and np.mean(b.heights + 500 > 0.05) < 0.2
    r = _terrain(["ridges"], regional_slope_deg=0.0, mean_depth_m=500.0, ridge_density_per_km2=30.0)
    assert np.abs(r.heights + 500).max() > 5.0


def test_generation_is_deterministic_and_seed_dependent():
    fams = ["fractal", "lineations", "ploughmarks", "sandwaves", "ridges", "boulders"]
    a, b, c = _terrain(fams, seed=3), _terrain(fams, seed=3), _terrain(fams, seed=4)
    np.testing.assert_array_equal(a.heights, b.heights)
    assert not np.array_equal(a.heights, c.heights)
    # Adding a family does not change the others' random streams.
    f1 = _terrain(["fractal"], seed=3, regional_slope_deg=0.0)
    f2 = _terrain(["fractal", "plain"], [1.0, 0.0], seed=3, regional_slope_deg=0.0)
    np.testing.assert_array_equal(f1.heights, f2.heights)


def test_terrain_config_is_validated():
    with pytest.raises(ConfigError, match="unknown"):
        from_dict(SimConfig, {"terrain": {"families": ["fractal", "volcano"]}})
    with pytest.raises(ConfigError, match="weights"):
        from_dict(SimConfig, {"terrain": {"families": ["fractal"], "weights": [1.0, 2.0]}})
    with pytest.raises(ConfigError, match="resolution_m"):
        from_dict(SimConfig, {"terrain": {"resolution_m": 2.0}})
    with pytest.raises(ConfigError, match="mean_depth_m"):
        from_dict(SimConfig, {"terrain": {"mean_depth_m": 5.0}})
    with pytest.raises(ConfigError, match="mean_depth_m"):
        from_dict(SimConfig, {"terrain": {"mean_depth_m": 7000.0}})
    assert from_dict(SimConfig, {"terrain": {"mean_depth_m": 150.0}}).terrain.mean_depth_m == 150.0
    with pytest.raises(ConfigError, match="sandwave_wavelength_jitter"):
        from_dict(SimConfig, {"terrain": {"sandwave_wavelength_jitter": 0.8}})
    with pytest.raises(ConfigError, match="pipeline_burial"):
        from_dict(SimConfig, {"terrain": {"pipeline_burial": 1.5}})
    cfg = from_dict(SimConfig, {"terrain": {"families": ["fractal", "fractal"], "weights": [1.0, 0.5]}})
    assert cfg.terrain.family_weights() == {"fractal": 1.5}
    assert dataclasses.is_dataclass(cfg.terrain)
