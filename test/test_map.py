"""`bathy-lc map`: the GeoTIFF (+ PNG) of an output bag, on a small simulated mission (helpers/processed.py).

The corrected grid must be more self-consistent than the DR one where passes overlap (mean depth spread over the
cells seen from more than one pass), its depths must agree with the simulator's terrain within the sonar noise,
and bad input must get one clear line (exit 2, no traceback).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_lc_ros.products import grid as mapping
from bathy_lc_ros.cli import main as cli_main
from helpers.processed import small_processed

RES = 4.0  # m: the test's submaps hold 1024 points (one per ~30 m^2), so coarser cells than a real survey's


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    return small_processed(tmp_path_factory)


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = cli_main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def sonar_noise_m(mission) -> float:
    """The simulated MBES range noise (1 sigma) at a mid-swath beam (45 deg incidence) at the survey altitude."""
    mb, alt = mission.config.mbes, mission.config.survey.altitude_m
    theta = math.radians(min(45.0, mb.swath_deg / 2))
    rng = alt / math.cos(theta)
    return (mb.range_noise_m + mb.range_noise_frac * rng) * (1 + mb.incidence_noise_gain * math.sin(theta) ** 2)


@pytest.mark.timeout(120)
def test_map_geotiff_png_spread_and_depths(processed, tmp_path, capsys):
    import rasterio

    out = tmp_path / "map.tif"
    rc, stdout, err = run(capsys, "map", processed.output_bag, "--output", out, "--resolution", RES)
    assert rc == 0, err
    png = out.with_suffix(".png")
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with rasterio.open(out) as ds:
        assert ds.count == 2 and ds.dtypes == ("float32", "float32") and math.isnan(ds.nodata)
        assert ds.descriptions == ("mean_depth_m", "depth_spread_m") and ds.crs is None
        assert ds.res == (RES, RES)
        tags = ds.tags()
        assert "local ENU metres" in tags["COORDINATES"] and tags["BATHY_LC_POSES"] == "corrected"
        depth, spread = ds.read(1), ds.read(2)
        west, north = ds.transform.c, ds.transform.f
    # the same numbers as the library's grids (the file is what the user gets)
    grids = mapping.grid_submaps(mapping.read_output_bag(processed.output_bag), RES)
    dr, cor = grids["dr"], grids["corrected"]
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(cor.depth))
    np.testing.assert_allclose(depth, cor.depth.astype(np.float32), equal_nan=True)
    assert (west, north) == (cor.x_min, cor.y_max)
    # corrected vs DR: mean spread over the cells seen from more than one pass (in both grids)
    mp = mapping.multi_pass(dr, cor)
    s_dr, s_cor = dr.mean_spread(mp), cor.mean_spread(mp)
    print(f"\nmulti-pass cells {int(mp.sum())}: mean depth spread DR {s_dr:.3f} m, corrected {s_cor:.3f} m")
    assert mp.sum() >= 100
    assert s_cor < s_dr, (s_cor, s_dr)
    assert f"dr {s_dr:.3f} m, corrected {s_cor:.3f} m" in stdout
    # depths against the simulator's terrain (map = odom at the first submap = world, up to the DR error there)
    noise = sonar_noise_m(processed.mission)
    X, Y = cor.cell_centres()
    ok = np.isfinite(cor.depth) & (cor.count >= 3)
    diff = cor.depth[ok] + processed.mission.terrain.height(X[ok], Y[ok])
    med, p90 = float(np.median(np.abs(diff))), float(np.percentile(np.abs(diff), 90))
    okd = np.isfinite(dr.depth) & (dr.count >= 3)
    med_dr = float(np.median(np.abs(dr.depth[okd] + processed.mission.terrain.height(X[okd], Y[okd]))))
    print(f"depth vs terrain over {int(ok.sum())} cells: median |error| {med:.3f} m (DR {med_dr:.3f} m), 90 % "
          f"{p90:.3f} m, bias {float(np.mean(diff)):+.3f} m; sonar noise {noise:.3f} m")
    assert med < noise and p90 < 3 * noise and abs(float(np.mean(diff))) < noise
    assert med <= med_dr * 1.05


def test_map_georeferenced_and_dr_poses(processed, tmp_path, capsys):
    import rasterio

    out = tmp_path / "utm.tif"
    rc, _, err = run(capsys, "map", processed.output_bag, "--output", out, "--resolution", 5, "--poses", "dr",
                     "--crs", "EPSG:32633", "--origin", 500000, 6500000)
    assert rc == 0, err
    grids = mapping.grid_submaps(mapping.read_output_bag(processed.output_bag), 5.0)
    with rasterio.open(out) as ds:
        assert ds.crs.to_epsg() == 32633 and ds.tags()["BATHY_LC_POSES"] == "dr"
        assert ds.transform.c == pytest.approx(500000 + grids["dr"].x_min)
        assert ds.transform.f == pytest.approx(6500000 + grids["dr"].y_max)
        np.testing.assert_allclose(ds.read(1), grids["dr"].depth.astype(np.float32), equal_nan=True)


def test_map_output_rules(processed, tmp_path, capsys):
    out = tmp_path / "m.tif"
    assert run(capsys, "map", processed.output_bag, "--output", out, "--resolution", 8)[0] == 0
    rc, _, err = run(capsys, "map", processed.output_bag, "--output", out, "--resolution", 8)
    assert rc == 2 and "already exists" in err
    assert run(capsys, "map", processed.output_bag, "--output", out, "--resolution", 6, "--overwrite")[0] == 0
    out.write_bytes(out.read_bytes() + b"user edit")  # changed since: not ours to replace any more
    rc, _, err = run(capsys, "map", processed.output_bag, "--output", out, "--overwrite")
    assert rc == 2 and "changed since" in err and out.read_bytes().endswith(b"user edit")
    rc, _, err = run(capsys, "map", processed.output_bag, "--output", processed.output_bag / "m.tif")
    assert rc == 2 and "input" in err


@pytest.mark.parametrize("args, pattern", [
    (["--resolution", "0"], "--resolution must be a positive"),
    (["--resolution", "-2"], "--resolution must be a positive"),
    (["--crs", "EPSG:999999", "--origin", "1", "2"], "--crs: unknown CRS 'EPSG:999999'"),
    (["--crs", "EPSG:4326", "--origin", "1", "2"], "not projected"),
    (["--crs", "EPSG:32633"], "--crs and --origin go together"),
])
def test_map_bad_arguments_one_line(processed, tmp_path, capsys, args, pattern):
    rc, _, err = run(capsys, "map", processed.output_bag, "--output", tmp_path / "x.tif", *args)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and pattern in lines[0] and lines[0].startswith("bathy-lc map: error:"), err
    assert not (tmp_path / "x.tif").exists() and not list(tmp_path.glob(".x.tif*"))


def test_map_of_a_bag_without_submaps_is_one_line(processed, tmp_path, capsys):
    rc, _, err = run(capsys, "map", processed.mission_bag, "--output", tmp_path / "x.tif")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "has no /submaps topic" in lines[0], err
    rc, _, err = run(capsys, "map", tmp_path / "nope", "--output", tmp_path / "x.tif")
    assert rc == 2 and "output bag not found" in err


def test_hillshade_lights_slopes_facing_the_sun():
    depth = np.tile(np.linspace(50, 40, 20), (10, 1))  # shoaling eastwards: a slope facing west
    west = mapping.hillshade(depth, 1.0, azimuth_deg=270.0, altitude_deg=45.0)
    east = mapping.hillshade(depth, 1.0, azimuth_deg=90.0, altitude_deg=45.0)
    assert np.nanmean(west) > np.nanmean(east) and np.all((west >= 0) & (west <= 1))


def test_each_point_is_gridded_once_and_passes_are_counted():
    from bathy_lc_ros import geometry as geo
    from bathy_lc_ros.types import Submap

    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-60, 60, 4000), rng.uniform(-20, 20, 4000), np.full(4000, -30.0)])
    # three consecutive submaps along x sharing pings, then a revisit (id 7) over the first one
    subs = [Submap(i, i + 1, geo.make_T(t=[40.0 * i, 0, 0]), 0, 0,
                   (pts - [40.0 * i, 0, 0]).astype(np.float32)) for i in range(3)]
    subs.append(Submap(7, 10, geo.make_T(t=[0, 0, 0]), 0, 0, pts.astype(np.float32)))
    masks = mapping.ownership_masks(subs)
    owned = [np.round(geo.transform_points(s.T_odom_submap, s.points[m].astype(float)), 3)
             for s, m in zip(subs, masks)]
    first_three = np.concatenate(owned[:3])
    assert len(np.unique(first_three, axis=0)) == len(first_three)  # no point twice among neighbours
    inp = mapping.MapInput(subs, None)
    g = mapping.grid_submaps(inp, 10.0, ("dr",))["dr"]
    assert g.passes.max() == 2 and (g.passes == 2).sum() > 0
