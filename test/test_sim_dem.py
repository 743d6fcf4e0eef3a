"""The ``dem`` terrain family (sim/terrain_dem.py): file formats and their orientation, resampling against the
analytic surface the DEM was sampled from, rotation, placement, scaling, and clear errors on bad files."""
import math

import numpy as np
import pytest

from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.config.sim import TerrainConfig
from bathy_lc_ros.sim.terrain import generate_terrain
from bathy_lc_ros.sim.terrain_dem import SAMPLE_DEM, load_dem

EXTENT = (0.0, 400.0, 0.0, 300.0)
CELL = 10.0


def _f(u, v):
    """The analytic seabed the test DEMs are sampled from (DEM axes, metres from the DEM centre)."""
    return 3.0 * np.sin(2 * np.pi * u / 400.0) * np.cos(2 * np.pi * v / 300.0) + 0.002 * u + 0.5 * np.sin(v / 37.0)


def _dem_file(tmp_path, ny=101, nx=121, name="dem.npz"):
    u = (np.arange(nx) - 0.5 * (nx - 1)) * CELL
    v = (np.arange(ny) - 0.5 * (ny - 1)) * CELL
    U, V = np.meshgrid(u, v)
    path = tmp_path / name
    np.savez(path, heights=_f(U, V), cell_m=CELL)
    return path


def _terrain(path, seed=0, **kw):
    cfg = TerrainConfig(families=("dem",), dem_path=str(path), mean_depth_m=100.0, regional_slope_deg=0.0, **kw)
    return generate_terrain(cfg, EXTENT, np.random.default_rng(seed))


def _grid_offsets(t):
    ny, nx = t.shape
    xs = np.arange(nx) * t.resolution - 0.5 * (nx - 1) * t.resolution
    ys = np.arange(ny) * t.resolution - 0.5 * (ny - 1) * t.resolution
    return np.meshgrid(xs, ys)


@pytest.mark.parametrize("rotation", [0.0, 90.0, 30.0])
def test_dem_resamples_the_surface_it_was_sampled_from(tmp_path, rotation):
    t = _terrain(_dem_file(tmp_path), dem_rotation_deg=rotation)
    X, Y = _grid_offsets(t)
    th = math.radians(rotation)  # the DEM turned by +rotation: DEM axes u, v of a world offset X, Y
    want = _f(math.cos(th) * X + math.sin(th) * Y, -math.sin(th) * X + math.cos(th) * Y)
    want = want - want.mean() - 100.0
    np.testing.assert_allclose(t.heights, want, atol=0.01)
    assert t.info["dem"]["cell_m"] == CELL and t.info["dem"]["window_offset_m"] == [0.0, 0.0]


def test_dem_relief_scaled_to_rms_and_random_window_is_drawn_from_the_seed(tmp_path):
    path = _dem_file(tmp_path)
    t = _terrain(path, dem_rms_m=0.5)
    assert float((t.heights + 100.0).std()) == pytest.approx(0.5, rel=1e-3)
    assert t.info["dem"]["relief_rms_m"] == pytest.approx(0.5)
    a, b, c = (_terrain(path, seed=s, dem_window="random") for s in (1, 1, 2))
    np.testing.assert_array_equal(a.heights, b.heights)
    oa, oc = np.array(a.info["dem"]["window_offset_m"]), np.array(c.info["dem"]["window_offset_m"])
    assert np.all(oa != oc)
    # The window stays on the DEM: the surface at the drawn offset, no edge clamping.
    X, Y = _grid_offsets(a)
    want = _f(X + oa[0], Y + oa[1])
    np.testing.assert_allclose(a.heights, want - want.mean() - 100.0, atol=0.01)
    # Depths instead of elevations: the relief inverted.
    d = _terrain(path, dem_depths=True)
    np.testing.assert_allclose(d.heights + 100.0, -(_terrain(path).heights + 100.0), atol=1e-4)


def test_esri_ascii_grid_rows_run_north_to_south_and_nodata_is_filled(tmp_path):
    rows = [[1, 2, 3, 4, 5], [6, 7, -9999, 9, 10], [11, 12, 13, 14, 15], [16, 17, 18, 19, 20]]  # north first
    text = "ncols 5\nnrows 4\nxllcorner 100.0\nyllcorner 200.0\ncellsize 2.5\nNODATA_value -9999\n"
    text += "\n".join(" ".join(str(v) for v in r) for r in rows) + "\n"
    path = tmp_path / "grid.asc"
    path.write_text(text)
    dem = load_dem(path)
    assert dem.cell_m == 2.5 and dem.heights.shape == (4, 5)
    assert dem.heights[0].tolist() == [16, 17, 18, 19, 20]  # row 0 = the southern edge = the file's last line
    assert math.isnan(dem.heights[2, 2]) and np.isfinite(dem.heights).sum() == 19


def test_bad_dem_files_give_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        _terrain(tmp_path / "missing.npz")
    with pytest.raises(ConfigError, match="covers 120 x 100 m .* needs 400 x 300 m"):
        _terrain(_dem_file(tmp_path, ny=11, nx=13))  # 120 x 100 m for a 400 x 300 m terrain
    (tmp_path / "x.tif").write_bytes(b"II*\x00")
    with pytest.raises(ConfigError, match="unknown DEM format '.tif'"):
        _terrain(tmp_path / "x.tif")
    np.save(tmp_path / "nocell.npy", np.zeros((50, 50)))
    with pytest.raises(ConfigError, match="set terrain.dem_cell_m"):
        _terrain(tmp_path / "nocell.npy")
    holes = np.full((60, 60), np.nan)
    holes[:20] = 0.0
    np.save(tmp_path / "holes.npy", holes)
    with pytest.raises(ConfigError, match="67 % of the grid has no data"):
        _terrain(tmp_path / "holes.npy", dem_cell_m=10.0)
    (tmp_path / "short.asc").write_text("ncols 3\nnrows 3\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3 4 5\n")
    with pytest.raises(ConfigError, match="5 values for a 3 x 3 grid"):
        load_dem(tmp_path / "short.asc")
    with pytest.raises(ConfigError, match="dem_window"):
        from_dict(TerrainConfig, {"dem_window": "middle"})


def test_shipped_sample_dem_is_real_relief_with_square_cells():
    dem = load_dem(SAMPLE_DEM)
    assert dem.heights.shape == (428, 403) and dem.cell_m == pytest.approx(74.4, abs=0.1)
    assert 200.0 < dem.heights.min() < 300.0 and 1000.0 < dem.heights.max() < 1100.0  # ridge-and-valley, metres


def _write_asc(path, z, cell):
    """``z[j, i]`` with row 0 south, written as an ESRI ASCII grid (rows north first)."""
    with open(path, "w") as f:
        f.write(f"ncols {z.shape[1]}\nnrows {z.shape[0]}\nxllcorner 500000\nyllcorner 6000000\n"
                f"cellsize {cell}\nNODATA_value -9999\n")
        for row in z[::-1]:
            f.write(" ".join(f"{v:.3f}" for v in row) + "\n")


def test_simulate_over_a_survey_dem_at_its_own_depth(tmp_path, capsys):
    """`bathy-lc simulate --dem FILE`: the mission flies over that seabed, at the DEM's depth, with no slope of the
    preset's on top; a DEM too small for the survey is a one-line error before anything is written."""
    from bathy_lc_ros.cli import main
    from bathy_lc_ros.sim.mission import load_sidecar
    from helpers.missions import short_tiny_args

    n = 700
    j, i = np.mgrid[0:n, 0:n] * 2.0
    z = -85.0 + 2.0 * np.sin(i / 53.0) * np.cos(j / 71.0) + 0.8 * np.sin((i + j) / 23.0)
    _write_asc(tmp_path / "survey.asc", z, 2.0)
    out = tmp_path / "bag"
    rc = main(["simulate", *short_tiny_args(tmp_path), "--dem", str(tmp_path / "survey.asc"), "--output", str(out),
               "--no-progress", "--no-figure"])
    assert rc == 0
    md = load_sidecar(out)
    assert md["terrain"]["families"] == {"dem": 1.0} and md["terrain"]["dem"]["cell_m"] == 2.0
    assert md["config"]["terrain"]["regional_slope_deg"] == 0.0
    assert md["terrain"]["depth_mean_m"] == pytest.approx(85.0, abs=0.2)
    # The relief is the DEM's: the seabed range within a few cm of the DEM's own over the same window.
    assert md["terrain"]["relief_std_m"] == pytest.approx(md["terrain"]["dem"]["relief_rms_unscaled_m"], rel=1e-6)
    capsys.readouterr()
    _write_asc(tmp_path / "small.asc", z[:100, :100], 2.0)
    rc = main(["simulate", *short_tiny_args(tmp_path), "--dem", str(tmp_path / "small.asc"), "--output",
               str(tmp_path / "bag2"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc != 0 and "the DEM covers 198 x 198 m" in err and "Traceback" not in err
    assert not (tmp_path / "bag2").exists()


def test_a_non_numeric_grid_value_is_named_once(tmp_path):
    (tmp_path / "bad.asc").write_text("ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4 x 6\n")
    with pytest.raises(ConfigError) as e:
        load_dem(tmp_path / "bad.asc")
    assert str(e.value) == f"terrain.dem_path: {tmp_path / 'bad.asc'}: non-numeric values in the grid"
