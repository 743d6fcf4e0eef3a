"""Hard seabeds: sand waves with varying wavelength and megaripples, a straight trench, a pipeline, and the presets
built on them (sandwaves, flat, trench, weak_nav): measured from the generated height fields and missions."""
import dataclasses
import hashlib
import math

import numpy as np
import pytest
from scipy.ndimage import uniform_filter, uniform_filter1d
from scipy.signal import hilbert

from bathy_lc_ros.config.base import ConfigError
from bathy_lc_ros.config.sim import TerrainConfig
from bathy_lc_ros.sim.mission import simulate_mission, survey_footprint, surveyed_terrain_stats
from bathy_lc_ros.sim.presets import get_preset, replace_section
from bathy_lc_ros.sim.terrain import generate_terrain
from bathy_lc_ros.sim.terrain_features import axis_crosses_rectangle

DEPTH = 150.0
NEW_PRESETS = ("sandwaves", "flat", "trench", "weak_nav", "low_relief", "noisy_mbes", "misnav", "glacial", "real_dem")


def _terrain(families, size=(800.0, 600.0), seed=0, res=1.0, **kw):
    cfg = TerrainConfig(families=tuple(families), regional_slope_deg=0.0, mean_depth_m=DEPTH, resolution_m=res, **kw)
    return generate_terrain(cfg, (0.0, size[0], 0.0, size[1]), np.random.default_rng(seed))


def _spectrum(h: np.ndarray, res: float):
    """Hann-windowed power spectrum (half plane) with its wavenumber grids (cycles/m)."""
    h = h.astype(np.float64) - h.mean()
    win = np.hanning(h.shape[0])[:, None] * np.hanning(h.shape[1])[None, :]
    P = np.abs(np.fft.rfft2(h * win)) ** 2
    kx = np.fft.rfftfreq(h.shape[1], res)[None, :]
    ky = np.fft.fftfreq(h.shape[0], res)[:, None]
    return P, kx, ky


def _peak_wavelength(h, res, kmin=1 / 200, kmax=1 / 3):
    """Wavelength at the maximum of the radially binned power spectrum."""
    P, kx, ky = _spectrum(h, res)
    k = np.hypot(kx, ky)
    edges = np.arange(kmin, kmax, 1.0 / (2 * max(h.shape) * res))
    pw = np.bincount(np.digitize(k.ravel(), edges), P.ravel(), len(edges) + 1)[1:-1]
    i = int(np.argmax(pw))
    return 2.0 / (edges[i] + edges[i + 1])


def _centroid_wavelength(h, res, kmin, kmax):
    """1 / power-weighted mean wavenumber over kmin..kmax."""
    P, kx, ky = _spectrum(h, res)
    k = np.hypot(kx, ky)
    band = (k > kmin) & (k < kmax)
    return P[band].sum() / (P[band] * k[band]).sum()


def _local_wavenumber_deviation(h, res, lam):
    """Waves propagating along x: relative deviation of the local wavenumber from 1 / lam (analytic phase of each
    row band-passed around 1 / lam, smoothed over a wavelength; where the waves have amplitude)."""
    k0 = 1.0 / lam
    F = np.fft.rfft(h - h.mean(axis=1, keepdims=True), axis=1)
    k = np.fft.rfftfreq(h.shape[1], res)
    F[:, (k < 0.5 * k0) | (k > 1.6 * k0)] = 0
    a = hilbert(np.fft.irfft(F, n=h.shape[1], axis=1), axis=1)
    kl = uniform_filter1d(np.gradient(np.unwrap(np.angle(a), axis=1), res, axis=1) / (2 * np.pi),
                          int(round(lam / res)), axis=1)
    env = np.abs(a)
    m = env > 0.5 * np.median(env)
    n = int(3 * lam / res)
    m[:, :n] = m[:, -n:] = False
    return kl[m] / k0 - 1.0


# ---------------------------------------------------------------------------------------------------------------
# Sand waves and megaripples


@pytest.mark.parametrize("lam,direction", [(25.0, -20.0), (40.0, 70.0)])
def test_sandwave_dominant_wavelength_matches_the_config(lam, direction):
    for seed in (0, 1):
        t = _terrain(["sandwaves"], (1000.0, 1000.0), seed, sandwave_wavelength_m=lam, sandwave_direction_deg=direction)
        assert _peak_wavelength(t.heights, t.resolution) == pytest.approx(lam, rel=0.06)
        # ... and the waves propagate in the configured direction (spectral peak, modulo 180 deg).
        P, kx, ky = _spectrum(t.heights, t.resolution)
        j, i = np.unravel_index(np.argmax(P), P.shape)
        ang = math.degrees(math.atan2(ky[j, 0], kx[0, i]))
        assert abs((ang - direction + 90.0) % 180.0 - 90.0) < 6.0


def test_sandwave_wavelength_jitter_varies_the_local_wavelength_smoothly():
    kw = dict(sandwave_wavelength_m=25.0, sandwave_direction_deg=0.0, sandwave_sinuosity_m=0.0)
    for seed in (0, 1, 2):
        regular = _terrain(["sandwaves"], (1200.0, 600.0), seed, **kw)
        jitter = _terrain(["sandwaves"], (1200.0, 600.0), seed, sandwave_wavelength_jitter=0.3, **kw)
        d0 = _local_wavenumber_deviation(regular.heights.astype(float), 1.0, 25.0)
        d1 = _local_wavenumber_deviation(jitter.heights.astype(float), 1.0, 25.0)
        assert d0.std() < 0.01  # strictly periodic without jitter
        assert 0.1 < d1.std() < 0.2  # jitter/2 RMS: the local wavelength varies by about +-30 % (2 sigma)
        lo, hi = np.percentile(d1, [5, 95])
        assert -0.45 < lo < -0.15 and 0.15 < hi < 0.45
        # The mean wavelength stays the configured one.
        assert _centroid_wavelength(jitter.heights, 1.0, 1 / 100, 1 / 15) == pytest.approx(25.0, rel=0.1)


def test_megaripples_add_a_band_near_the_sandwave_direction():
    kw = dict(sandwave_wavelength_m=25.0, sandwave_direction_deg=30.0, megaripple_wavelength_m=8.0)
    for seed in (0, 1, 2):
        plain = _terrain(["sandwaves"], seed=seed, **kw)
        rippled = _terrain(["sandwaves"], seed=seed, megaripple_amplitude_m=0.15, **kw)
        # Drawn after the sand waves: the difference is the megaripple field alone, patchy, half-height 0.15 m.
        diff = rippled.heights - plain.heights
        assert float(np.abs(diff).max()) == pytest.approx(1.2 * 0.15, rel=0.02)
        local_rms = np.sqrt(uniform_filter(diff.astype(float) ** 2, 16))  # over two megaripple wavelengths
        assert 0.05 < np.mean(local_rms < 0.02) < 0.5 and np.percentile(local_rms, 90) > 0.09  # in patches
        bands = []
        for t in (plain, rippled):
            P, kx, ky = _spectrum(t.heights, t.resolution)
            band = (np.hypot(kx, ky) > 0.8 / 8.0) & (np.hypot(kx, ky) < 1.25 / 8.0)
            bands.append(P[band].sum() / P.sum())
        assert bands[1] > 5 * bands[0]
        Pb = np.where(band, P, 0.0)
        j, i = np.unravel_index(np.argmax(Pb), P.shape)
        assert 1.0 / math.hypot(kx[0, i], ky[j, 0]) == pytest.approx(8.0, rel=0.1)
        ang = math.degrees(math.atan2(ky[j, 0], kx[0, i]))
        assert abs((ang - 30.0 + 90.0) % 180.0 - 90.0) < 23.0  # within +-20 deg of the sand waves


def test_megaripple_config_is_checked():
    with pytest.raises(ConfigError, match="megaripple_wavelength_m"):
        TerrainConfig(families=("sandwaves",), megaripple_amplitude_m=0.2, megaripple_wavelength_m=30.0,
                      sandwave_wavelength_m=25.0).check()
    TerrainConfig(families=("sandwaves",), megaripple_wavelength_m=30.0, sandwave_wavelength_m=25.0).check()


# ---------------------------------------------------------------------------------------------------------------
# Trench and pipeline


def _cross_section_minima(h, res, rows):
    """Sub-cell x position of the minimum of each row (parabola through the three lowest samples)."""
    out = []
    for j in rows:
        r = h[j].astype(float)
        i = int(np.argmin(r[1:-1])) + 1
        a, b, c = r[i - 1], r[i], r[i + 1]
        out.append((i + 0.5 * (a - c) / (a - 2 * b + c)) * res)
    return np.array(out)


@pytest.mark.parametrize("direction,offset,levee", [(60.0, 40.0, 0.3), (-45.0, -25.0, 0.0)])
def test_trench_has_the_configured_depth_width_direction_and_a_flat_bed_beside_it(direction, offset, levee):
    D, W = 3.0, 30.0
    t = _terrain(["trench"], (600.0, 500.0), trench_depth_m=D, trench_width_m=W, trench_direction_deg=direction,
                 trench_offset_m=offset, trench_levee_m=levee)
    rel = t.heights.astype(float) + DEPTH
    ny, nx = rel.shape
    # Signed distance of every node from the configured axis.
    th = math.radians(direction)
    X, Y = np.meshgrid(np.arange(nx) * t.resolution - 300.0, np.arange(ny) * t.resolution - 250.0)
    d = -X * math.sin(th) + Y * math.cos(th) - offset
    # Axis direction and position: the row minima lie on a line at the configured direction.
    rows = np.arange(100, ny - 100, 20)
    xm = _cross_section_minima(rel, t.resolution, rows)
    slope = np.polyfit(rows * t.resolution, xm, 1)[0]  # dx/dy along the axis
    assert math.degrees(math.atan2(1.0, slope)) % 180.0 == pytest.approx(direction % 180.0, abs=0.3)
    ym = rows * t.resolution - 250.0
    dist = -(xm - 300.0) * math.sin(th) + ym * math.cos(th) - offset
    assert np.abs(dist).max() < 0.2
    # Depth at the axis and half-depth width W / 2 (cosine profile), from a cross-section.
    assert rel.min() == pytest.approx(-D, abs=0.01)
    prof_d = np.linspace(-2 * W, 2 * W, 2001)
    cx, cy = -offset * math.sin(th), offset * math.cos(th)  # axis point nearest the centre (centred coords)
    prof = t.height(300.0 + cx - prof_d * math.sin(th), 250.0 + cy + prof_d * math.cos(th)) + DEPTH
    below_half = prof_d[prof < -0.5 * D]
    assert below_half.max() - below_half.min() == pytest.approx(W / 2, abs=1.0)
    if levee > 0:  # small levees just outside the rims, a flat bed beyond them on both sides
        assert prof.max() == pytest.approx(levee, abs=0.03)
        assert np.abs(np.abs(prof_d[np.argmax(prof)]) - 0.65 * W) < 1.5
        far = np.abs(d) > 1.2 * W
    else:  # rim to rim = W, flat right beyond the rims
        below_rim = prof_d[prof < -1e-3]
        assert below_rim.max() - below_rim.min() == pytest.approx(W, rel=0.05)
        assert prof.max() == 0.0
        far = np.abs(d) > 0.5 * W + 1.0
    assert np.abs(rel[far]).max() < 1e-3 and far.mean() > 0.5


def test_pipeline_stands_its_diameter_above_the_bed():
    kw = dict(pipeline_diameter_m=1.0, pipeline_direction_deg=20.0, pipeline_offset_m=5.0)
    fine = _terrain(["pipeline"], (120.0, 100.0), res=0.2, **kw)
    rel = fine.heights.astype(float) + DEPTH
    assert rel.max() == pytest.approx(1.0, abs=0.02) and rel.min() == pytest.approx(0.0, abs=1e-6)
    # Width of its upper half ~ the diameter (+ a cell: highest point within half a cell); the bed beside it
    # untouched.
    th = math.radians(20.0)
    d = np.linspace(-3, 3, 601)
    prof = fine.height(60.0 - (5.0 + d) * math.sin(th), 50.0 + (5.0 + d) * math.cos(th)) + DEPTH
    up = d[prof > 0.55]
    assert 1.0 < up.max() - up.min() < 1.4
    assert np.abs(prof[np.abs(d) > 1.0]).max() < 1e-6
    # On the default 1 m grid the pipe does not vanish between nodes: every grid column (crossing the pipe at 70
    # deg) has a node at its full height.
    coarse = _terrain(["pipeline"], (120.0, 100.0), **kw)
    top = (coarse.heights.astype(float) + DEPTH)[:, 10:-10].max(axis=0)
    assert top.min() == pytest.approx(1.0, abs=1e-4)
    # Partial burial lowers the exposed top; a scour trough lowers the bed beside the pipe.
    buried = _terrain(["pipeline"], (120.0, 100.0), res=0.2, pipeline_burial=0.4, pipeline_scour_m=0.3, **kw)
    rb = buried.heights.astype(float) + DEPTH
    assert rb.max() == pytest.approx(0.6, abs=0.02)
    assert -0.3 * 0.6 - 0.02 < rb.min() < -0.1
    # Burial varying along the pipe: partly buried, partly exposed, deterministic in the seed.
    varying = [_terrain(["pipeline"], (400.0, 300.0), seed=s, pipeline_burial=0.5, pipeline_burial_variation=0.5,
                        **kw) for s in (3, 3, 4)]
    top = (varying[0].heights.astype(float) + DEPTH).max(axis=0)[20:-20]
    assert top.min() < 0.1 and top.max() > 0.9
    np.testing.assert_array_equal(varying[0].heights, varying[1].heights)
    assert not np.array_equal(varying[0].heights, varying[2].heights)


def test_straight_features_must_cross_the_terrain_and_the_survey():
    with pytest.raises(ConfigError, match="trench_offset_m"):
        _terrain(["trench"], (400.0, 300.0), trench_direction_deg=0.0, trench_offset_m=160.0)
    t = _terrain(["trench", "pipeline"], (400.0, 300.0), trench_direction_deg=0.0, trench_offset_m=140.0,
                 pipeline_direction_deg=90.0)
    assert t.info["axes"]["trench"] == {"point_xy": [200.0, 290.0], "direction_deg": 0.0}
    assert t.info["axes"]["pipeline"]["point_xy"] == [200.0, 150.0]
    square = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]])
    assert axis_crosses_rectangle({"point_xy": [50.0, 50.0], "direction_deg": 30.0}, square)
    assert not axis_crosses_rectangle({"point_xy": [50.0, 150.0], "direction_deg": 0.0}, square)
    assert not axis_crosses_rectangle({"point_xy": [250.0, 0.0], "direction_deg": 135.0}, square)
    # In a mission: an axis inside the terrain but outside the surveyed swaths is a config error.
    small = replace_section(get_preset("trench"), survey=dict(num_lines=2, line_length_m=300.0),
                            mbes=dict(num_beams=32, ping_decimation=20))
    m = simulate_mission(small, 0)
    xmin, xmax, ymin, ymax = m.terrain.extent
    with pytest.raises(ConfigError, match="misses the surveyed area"):
        simulate_mission(replace_section(small, terrain=dict(trench_direction_deg=0.0,
                                                             trench_offset_m=0.5 * (ymax - ymin) - 20.0)), 0)


# ---------------------------------------------------------------------------------------------------------------
# Presets


def _small(name):
    return replace_section(get_preset(name), survey=dict(num_lines=2, line_length_m=300.0), mbes=dict(num_beams=64))


def _digest(m) -> str:
    h = hashlib.sha256()
    for a in (m.terrain.heights, m.gt.poses, m.dr.poses, m.ping_stamps_ns, *[p.points for p in m.pings]):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("name", NEW_PRESETS)
def test_new_presets_simulate_deterministically_in_their_seed(name):
    cfg = _small(name)
    a, b, c = simulate_mission(cfg, 3), simulate_mission(cfg, 3), simulate_mission(cfg, 4)
    assert _digest(a) == _digest(b) != _digest(c)
    assert a.metadata["preset"] == name and len(a.pings) > 500
    assert a.metadata["revisit"]["footprint_overlap_fraction"] > 0.5
    s = a.metadata["terrain"]["surveyed"]
    if name == "glacial":
        assert 450.0 < s["depth_min_m"] and s["depth_max_m"] < 550.0
    elif name not in ("weak_nav", "misnav"):  # the demo terrain
        assert 100.0 < s["depth_min_m"] and s["depth_max_m"] < 200.0
    alt = a.gt.poses[:, 2, 3] - a.terrain.height(a.gt.poses[:, 0, 3], a.gt.poses[:, 1, 3])
    assert abs(np.median(alt) - cfg.survey.altitude_m) < 2.0


def test_preset_drift_and_geometry():
    demo = get_preset("demo")
    for name in NEW_PRESETS:
        cfg = get_preset(name)
        assert (cfg.survey.num_lines, cfg.survey.line_length_m) == (demo.survey.num_lines, demo.survey.line_length_m)
    sw = get_preset("sandwaves")
    assert 40.0 <= sw.survey.altitude_m <= 50.0 and 100.0 <= sw.terrain.mean_depth_m <= 200.0
    assert sw.dr.heading_rw_deg_per_sqrt_h > demo.dr.heading_rw_deg_per_sqrt_h
    assert np.hypot(*sw.dr.velocity_bias_mps) > np.hypot(*demo.dr.velocity_bias_mps)
    assert get_preset("flat").dr == get_preset("trench").dr == demo.dr
    lr, nm = get_preset("low_relief"), get_preset("noisy_mbes")
    assert (nm.terrain, nm.survey, nm.dr) == (lr.terrain, lr.survey, lr.dr)
    assert (nm.mbes.range_noise_m, nm.mbes.range_noise_frac) == (2 * lr.mbes.range_noise_m, 2 * lr.mbes.range_noise_frac)
    assert dataclasses.replace(nm.mbes, range_noise_m=lr.mbes.range_noise_m, range_noise_frac=lr.mbes.range_noise_frac) == lr.mbes
    wn = get_preset("weak_nav")
    assert wn.terrain == demo.terrain and wn.survey == demo.survey and wn.mbes == demo.mbes
    for key in ("heading_bias_deg", "heading_rw_deg_per_sqrt_h", "velocity_scale_error"):
        assert getattr(wn.dr, key) == pytest.approx(5 * getattr(demo.dr, key))
    np.testing.assert_allclose(wn.dr.velocity_bias_mps, 5 * np.array(demo.dr.velocity_bias_mps))
    mn = get_preset("misnav")  # the demo mission, with DR errors no constant bias explains
    assert (mn.terrain, mn.survey, mn.mbes) == (demo.terrain, demo.survey, demo.mbes)
    assert mn.dr.heading_deviation_deg > 0 and mn.dr.current_error_mps > 0 and demo.dr.current_error_mps == 0
    assert dataclasses.replace(mn.dr, heading_deviation_deg=0.0, heading_deviation_phase_deg=0.0,
                               current_error_mps=0.0, current_period_h=demo.dr.current_period_h,
                               current_phase_deg=0.0) == demo.dr
    gl = get_preset("glacial")  # the demo survey and sonar, 2.5x its drift
    assert (gl.survey, gl.mbes) == (demo.survey, demo.mbes)
    for key in ("heading_bias_deg", "heading_rw_deg_per_sqrt_h", "velocity_scale_error"):
        assert getattr(gl.dr, key) == pytest.approx(2.5 * getattr(demo.dr, key))
    # The DR error at the revisit pairs scales with the drift: ~5x the demo's (same seed, cut-down survey).
    off = [simulate_mission(replace_section(_small(n), mbes=dict(num_beams=32)), 1).metadata["revisit"]
           ["dr_offset_median_m"] for n in ("demo", "weak_nav")]
    assert 4.0 < off[1] / off[0] < 6.0


def _disc_relief(terrain, radius=100.0, step=4.0, spacing=150.0):
    """Per disc of ``radius`` on a grid over the terrain: the std of the heights about their best-fit plane (m)."""
    x0, x1, y0, y1 = terrain.extent
    out = []
    for cx in np.arange(x0 + radius, x1 - radius, spacing):
        for cy in np.arange(y0 + radius, y1 - radius, spacing):
            gx, gy = np.mgrid[cx - radius:cx + radius:step, cy - radius:cy + radius:step].reshape(2, -1)
            inside = np.hypot(gx - cx, gy - cy) < radius
            gx, gy = gx[inside], gy[inside]
            h = terrain.height(gx, gy)
            A = np.c_[gx, gy, np.ones_like(gx)]
            out.append(float(np.std(h - A @ np.linalg.lstsq(A, h, rcond=None)[0])))
    return np.array(out)


def test_glacial_preset_is_subdued_and_elongated_along_the_flow():
    """Between low_relief and the demo's relief within a submap, and weakly constrained along the ice flow:
    the heights vary far less along the lineations than across them."""
    medians = {}
    for name in ("low_relief", "glacial", "demo"):
        cfg = get_preset(name).terrain
        t = generate_terrain(dataclasses.replace(cfg, regional_slope_deg=0.0), (0.0, 1400.0, 0.0, 1400.0),
                             np.random.default_rng(0))
        medians[name] = float(np.median(_disc_relief(t)))
    assert medians["low_relief"] < 0.5 < 0.8 < medians["glacial"] < 2.2 < medians["demo"], medians
    cfg = get_preset("glacial").terrain
    t = _terrain(("lineations",), size=(1400.0, 1400.0), res=2.0, lineation_wavelength_m=cfg.lineation_wavelength_m,
                 lineation_aspect=cfg.lineation_aspect, lineation_direction_deg=cfg.lineation_direction_deg)
    th = math.radians(cfg.lineation_direction_deg)
    x, y = np.mgrid[300.0:1100.0:10.0, 300.0:1100.0:10.0].reshape(2, -1)
    along = t.height(x + 5 * math.cos(th), y + 5 * math.sin(th)) - t.height(x, y)
    across = t.height(x - 5 * math.sin(th), y + 5 * math.cos(th)) - t.height(x, y)
    assert np.std(along) < 0.25 * np.std(across)


def test_flat_preset_relief_is_at_most_3_m_over_the_surveyed_area():
    # The full demo-size survey; few beams and pings (the terrain and the relief do not depend on them).
    cfg = replace_section(get_preset("flat"), mbes=dict(num_beams=16, ping_decimation=50))
    for seed in (0, 1, 2):
        m = simulate_mission(cfg, seed)
        s = m.metadata["terrain"]["surveyed"]
        assert s["relief_m"] <= 3.0 and s["area_km2"] > 1.5
        assert 100.0 < s["depth_min_m"] < s["depth_max_m"] < 200.0
        assert s == surveyed_terrain_stats(m.terrain, survey_footprint(m.plan))


def test_trench_preset_trench_crosses_lines_and_revisit():
    m = simulate_mission(replace_section(get_preset("trench"), mbes=dict(num_beams=16, ping_decimation=50)), 0)
    axis = m.metadata["terrain"]["axes"]["trench"]
    th = math.radians(axis["direction_deg"])
    normal = np.array([-math.sin(th), math.cos(th)])
    side = (m.gt.poses[:, :2, 3] - np.array(axis["point_xy"])) @ normal
    # Every lawn-mower line and the revisit line changes side of the trench axis (crosses the trench).
    stamps = m.gt.stamps_ns
    for line in m.metadata["lines"]:
        sel = (stamps >= line["first_ping_ns"]) & (stamps <= line["last_ping_ns"])
        assert side[sel].min() < -50.0 and side[sel].max() > 50.0, line
    # Diagonal to the lines (east) and far from parallel to the revisit line.
    rev = m.plan.revisit_segments[0]
    rev_dir = math.degrees(math.atan2(*(rev[1] - rev[0])[::-1]))
    for a in (0.0, rev_dir):
        assert 30.0 < abs((axis["direction_deg"] - a + 90.0) % 180.0 - 90.0)
