"""Named mission presets (:class:`SimConfig` instances). Numbers: seed 0, shared 2-core Xeon VM (bench/results).

``tiny`` - tests and quick pipeline runs (simulate ~2.5 s, write bag + sidecars ~1.5 s)
    4 lawn-mower lines of 600 m heading east (ENU yaw 0), 50 m altitude, 256 beams over 120 deg
    (nominal swath 173 m), 30 % overlap (line spacing 121 m), 40 m Dubins turns, then one revisit line at
    60 deg across all four lines (~760 m; ~650 m of it over earlier swaths, 87 % of its returns).
    4.3 km, 0.59 h at 2 m/s. Ping rate ~5.4 Hz from the two-way time, decimated x3 (~1.1 m ping spacing):
    ~3.9 k pings, ~0.96 M points. DR deliberately strong for its short duration (1 deg/sqrt(h) heading walk,
    ~5 mm/s velocity bias): final error ~3 m, max ~21 m, revisit ~9 m off the earlier lines (median).
``demo`` - the README demo (simulate ~7-12 s, write ~3 s; a few minutes through the pipeline on 2 cores)
    5 lines of 1.4 km, 75 m altitude, 400 beams over 130 deg (swath 322 m), 20 % overlap (spacing 257 m):
    ~1.4 x 1.4 km surveyed (1.9 km^2 with the swath), plus one revisit line at 55 deg (~1.7 km over earlier
    swaths). 10.5 km, 1.16 h at 2.5 m/s; ping rate ~3.5 Hz decimated x2 (~1.4 m spacing): ~7.3 k pings,
    ~2.8 M points. DR final error ~31 m, revisit ~9-10 m off (median, max ~29 m).
``paper`` - paper scale (Tan et al. 2023: ~10 km^2 under Thwaites glacier, ~6 h, Hugin + EM 2040)
    11 lines of 3.4 km, 90 m altitude, 400 beams over 130 deg (swath 386 m), 25 % overlap (spacing 290 m):
    11.2 km^2, plus one long revisit line at 50 deg (the paper's orange track, ~4.3 km over earlier swaths).
    46 km, 5.8 h at 2.2 m/s; ping rate ~3 Hz decimated x2: ~31 k pings, ~12 M points (simulate ~45-75 s,
    ~1.5 GB RAM). Hours of drift (0.3 deg/sqrt(h) heading walk, 0.3 % scale, ~2 mm/s current bias): final
    error ~80 m, revisit line ~18 m off the earlier lines (median, max ~77 m).

``tiny``, ``demo``, ``paper`` and ``weak_nav`` use the default terrain mix (fractal relief + glacial lineations +
iceberg ploughmarks + ridges/escarpments + boulder fields, ~600 m deep, relief std 6-15 m); change it with
``--terrain`` or the ``terrain.families`` / ``terrain.weights`` keys of a YAML config (e.g. ``--terrain plain``
for the featureless hard case, ``--terrain fractal,sandwaves:0.5``).

Hard seabeds, all on the demo's lines (5 x 1.4 km, 2.5 m/s, revisit at 55 deg; simulate ~6-9 s each, write
~2-3 s; ~70-75 s through ``bathy-lc process`` on 2 cores, sandwaves and trench seed 0).
DR error at the revisit = the sidecar's ``revisit.dr_offset_median_m`` / ``dr_offset_max_m`` (revisit ping vs
the nearest earlier ping, what a loop closure has to correct; the minimum is ~0 m where the revisit crosses the
last line just after it); relief = max - min of the seabed over the lawn-mower swaths (``terrain.surveyed``),
regional slope included. Seeds 0 / 1 / 2:

``sandwaves`` - periodic, ambiguous seabed: a shift by whole wavelengths or along the crests fits almost as well
    Sand waves 25 m +- 30 % (wavelength jitter), 1.5 m half-height in patches, crests 4 m sinuous, with 0.15 m
    (0.3 m high) megaripples of 8 m on top, over a weak fractal (weight 0.1: 0.4 m RMS); 150 m deep, 0.1 deg
    slope. 45 m altitude (swath 193 m, line spacing 154 m: 1.4 x 0.8 km, 1.1 km^2), decimation 3 (~6.6 k pings,
    2.6 M points, 1.06 h, 9.5 km). Relief 5.2 / 5.9 / 7.5 m, depth 146-154 m. DR 1.5 deg/sqrt(h) heading walk,
    0.8 deg bias, (10, -7) mm/s velocity bias: revisit 24 / 28 / 36 m off (median; max 62 / 43 / 73 m), i.e.
    more than the crest spacing; final error 67 / 45 / 78 m.
``flat`` - featureless plain: ``plain`` (0.15 m RMS) + a very weak fractal (weight 0.05: 0.2 m RMS), 150 m deep,
    0.03 deg slope. Demo survey, MBES and DR (75 m altitude, ~7.3 k pings, 2.8 M points, 1.9 km^2). Relief
    2.1 / 2.5 / 2.4 m (<= 3 m), depth 148.7-151.3 m. Revisit 9.7 / 6.3 / 13.9 m off (max 28 / 12 / 33 m), as demo.
``trench`` - degenerate along one axis: the ``flat`` plain without the fractal, crossed by one straight trench
    (3 m deep, 30 m rim to rim, 0.3 m levees) at -45 deg through the terrain centre: diagonal to the lines (45 deg)
    and to the revisit line (100 deg), which all cross it. Demo survey, MBES and DR. Relief 4.3-4.4 m, depth
    149.1-153.4 m. Revisit 9.7 / 6.3 / 13.9 m off (max 28 / 12 / 34 m), as demo.
``weak_nav`` - the demo with 5x its DR drift (heading bias 2 deg, heading walk 3 deg/sqrt(h), scale error 2 %,
    velocity bias (15, -10) mm/s): revisit 48 / 33 / 70 m off (median; max 143 / 60 / 167 m) vs the demo's
    9.7 / 6.5 / 13.9 m (max 29 / 12 / 33 m), 5.0x; final error 155 / 64 / 177 m. Terrain as demo: relief
    46 / 63 / 51 m, depth 566-629 m.
``glacial`` - a glacial shelf unlike the default mix: subdued mega-scale glacial lineations (1.5 m RMS, 120 m
    apart, 20x longer than wide along 60 deg, so every submap is weakly constrained along the flow, which the
    revisit line at 55 deg follows) + sparse ploughmarks (2 per km^2, 2 m deep) + a weak fractal, 500 m deep,
    0.3 deg slope; detrended relief std ~1.5 m in a 100 m radius (demo ~2.8 m, low_relief ~0.3 m). Demo survey
    and MBES; 2.5x the demo's DR drift: revisit 24 m off (median, max 71 m) on seed 0.
``real_dem`` - real relief: the shipped USGS land DEM (ridge-and-valley, ``data/dem/README.md``) shrunk 12x to
    6.2 m cells, its relief scaled to 0.6 m RMS at 130 m depth (~2 m within a 200 m submap) + the plain's 0.15 m
    micro-relief, a DEM window drawn per seed; demo survey, MBES and DR (results/real_dem).
``noisy_mbes`` - a mis-specified sensor: ``low_relief`` with twice the MBES range noise (0.10 m + 0.2 % of range,
    times the incidence gain: ~0.4-0.8 m at the outer beams at 130 m depth, older or poorly calibrated multibeams).
    Terrain, survey and DR as ``low_relief``. The verifier's slope and sigma thresholds were measured at the
    simulator's noise; here its covariance is over-confident (docs/verification.md, "Known limit").
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from ..config.base import ConfigError, from_dict, to_dict
from ..config.sim import DrConfig, MbesConfig, SimConfig, SurveyConfig, TerrainConfig
from .randomize import randomized

PRESETS: dict[str, SimConfig] = {
    "tiny": SimConfig(
        name="tiny",
        terrain=TerrainConfig(margin_m=120.0),
        survey=SurveyConfig(speed_mps=2.0, altitude_m=50.0, num_lines=4, line_length_m=600.0, overlap=0.3,
                            turn_radius_m=40.0, num_revisit_lines=1, revisit_angle_deg=60.0,
                            revisit_extension_m=60.0),
        mbes=MbesConfig(num_beams=256, swath_deg=120.0, ping_decimation=3),
        dr=DrConfig(heading_bias_deg=0.5, heading_rw_deg_per_sqrt_h=1.0, velocity_scale_error=0.005,
                    velocity_noise_mps=0.01, velocity_bias_mps=(0.004, -0.003), depth_drift_m_per_h=0.2),
    ),
    "demo": SimConfig(
        name="demo",
        survey=SurveyConfig(speed_mps=2.5, altitude_m=75.0, num_lines=5, line_length_m=1400.0, overlap=0.2,
                            turn_radius_m=50.0, num_revisit_lines=1, revisit_angle_deg=55.0,
                            revisit_extension_m=80.0),
        mbes=MbesConfig(num_beams=400, swath_deg=130.0, ping_decimation=2),
        dr=DrConfig(heading_bias_deg=0.4, heading_rw_deg_per_sqrt_h=0.6, velocity_scale_error=0.004,
                    velocity_bias_mps=(0.003, -0.002)),
    ),
    "paper": SimConfig(
        name="paper",
        survey=SurveyConfig(speed_mps=2.2, altitude_m=90.0, num_lines=11, line_length_m=3400.0, overlap=0.25,
                            turn_radius_m=60.0, num_revisit_lines=1, revisit_angle_deg=50.0,
                            revisit_extension_m=150.0),
        mbes=MbesConfig(num_beams=400, swath_deg=130.0, ping_decimation=2),
        dr=DrConfig(heading_bias_deg=0.3, heading_rw_deg_per_sqrt_h=0.3, velocity_scale_error=0.003,
                    velocity_bias_mps=(0.0015, -0.001)),
    ),
}

# Hard seabeds, demo-size. The demo's survey, MBES and DR (shared, so that they stay equal to the demo's).
_DEMO = PRESETS["demo"]


def _scaled_drift(dr: DrConfig, k: float) -> DrConfig:
    """``dr`` with its heading bias, heading random walk, DVL scale error and velocity bias times ``k``."""
    return dataclasses.replace(dr, heading_bias_deg=k * dr.heading_bias_deg,
                               heading_rw_deg_per_sqrt_h=k * dr.heading_rw_deg_per_sqrt_h,
                               velocity_scale_error=k * dr.velocity_scale_error,
                               velocity_bias_mps=tuple(k * v for v in dr.velocity_bias_mps))

_SHALLOW_SURVEY = dataclasses.replace(_DEMO.survey, altitude_m=45.0)  # 100-200 m deep shelf seas
_SHALLOW_MBES = dataclasses.replace(_DEMO.mbes, ping_decimation=3)  # ping rate ~1.5x the demo's at 45 m
PRESETS.update({
    "sandwaves": SimConfig(
        name="sandwaves",
        terrain=TerrainConfig(families=("sandwaves", "fractal"), weights=(1.0, 0.1), mean_depth_m=150.0,
                              regional_slope_deg=0.1,
                              sandwave_amplitude_m=1.5, sandwave_wavelength_m=25.0, sandwave_sinuosity_m=4.0,
                              sandwave_wavelength_jitter=0.3, megaripple_amplitude_m=0.15,
                              megaripple_wavelength_m=8.0),
        survey=_SHALLOW_SURVEY, mbes=_SHALLOW_MBES,
        dr=DrConfig(heading_bias_deg=0.8, heading_rw_deg_per_sqrt_h=1.5, velocity_scale_error=0.004,
                    velocity_bias_mps=(0.010, -0.007)),
    ),
    "flat": SimConfig(
        name="flat",
        terrain=TerrainConfig(families=("plain", "fractal"), weights=(1.0, 0.05), mean_depth_m=150.0,
                              regional_slope_deg=0.03),
        survey=_DEMO.survey, mbes=_DEMO.mbes, dr=_DEMO.dr,
    ),
    "trench": SimConfig(
        name="trench",
        terrain=TerrainConfig(families=("plain", "trench"), mean_depth_m=150.0, regional_slope_deg=0.03,
                              trench_depth_m=3.0, trench_width_m=30.0, trench_direction_deg=-45.0),
        survey=_DEMO.survey, mbes=_DEMO.mbes, dr=_DEMO.dr,
    ),
    "low_relief": SimConfig(
        name="low_relief",
        terrain=TerrainConfig(families=("fractal",), mean_depth_m=130.0, regional_slope_deg=0.1,
                              fractal_rms_m=0.8, fractal_beta=3.0),
        survey=_DEMO.survey, mbes=_DEMO.mbes, dr=_DEMO.dr,
    ),
    "weak_nav": SimConfig(
        name="weak_nav",
        survey=_DEMO.survey, mbes=_DEMO.mbes,
        dr=_scaled_drift(_DEMO.dr, 5.0),
    ),
    "misnav": SimConfig(
        name="misnav",
        survey=_DEMO.survey, mbes=_DEMO.mbes,
        dr=dataclasses.replace(_DEMO.dr, heading_deviation_deg=0.3, heading_deviation_phase_deg=30.0,
                               current_error_mps=0.01, current_period_h=3.0, current_phase_deg=60.0),
    ),
})
_LOW = PRESETS["low_relief"]
PRESETS["noisy_mbes"] = dataclasses.replace(_LOW, name="noisy_mbes", mbes=dataclasses.replace(
    _LOW.mbes, range_noise_m=2 * _LOW.mbes.range_noise_m, range_noise_frac=2 * _LOW.mbes.range_noise_frac))
PRESETS["real_dem"] = SimConfig(
    name="real_dem",
    terrain=TerrainConfig(families=("dem", "plain"), weights=(1.0, 1.0), mean_depth_m=130.0, regional_slope_deg=0.1,
                          dem_cell_m=6.2, dem_rms_m=0.6, dem_window="random"),
    survey=_DEMO.survey, mbes=_DEMO.mbes, dr=_DEMO.dr,
)
PRESETS["glacial"] = SimConfig(
    name="glacial",
    terrain=TerrainConfig(families=("lineations", "ploughmarks", "fractal"), weights=(1.0, 1.0, 0.15),
                          mean_depth_m=500.0, regional_slope_deg=0.3, lineation_amplitude_m=1.5,
                          lineation_wavelength_m=120.0, lineation_aspect=20.0, ploughmark_density_per_km2=2.0,
                          ploughmark_depth_m=2.0, ploughmark_berm_m=0.7),
    survey=_DEMO.survey, mbes=_DEMO.mbes,
    dr=_scaled_drift(_DEMO.dr, 2.5),
)


DESCRIPTIONS: dict[str, str] = {
    "tiny": "4 x 600 m lines + 1 crossing line, 50 m altitude, 256 beams, ~0.6 h: tests and quick runs",
    "demo": "5 x 1.4 km lines + 1 crossing line (~1.4 x 1.4 km), 75 m altitude, 400 beams, ~1.2 h: README demo",
    "paper": "11 x 3.4 km lines + 1 crossing line (~11 km^2), 90 m altitude, 400 beams, ~6 h: paper scale",
    "sandwaves": "demo lines at 45 m altitude over 150 m deep sand waves (25 m +- 30 %, megaripples); DR error at "
                 "the revisit > crest spacing: periodic, ambiguous seabed",
    "flat": "demo survey over a flat plain (<= 3 m relief, 150 m deep): featureless, near-degenerate seabed",
    "trench": "demo survey over a flat plain crossed by one straight 3 m x 30 m trench: degenerate along its axis",
    "low_relief": "demo survey over a 130 m deep, low-relief seabed (~2 m within a 200 m submap) "
                  "with the rough, short-wavelength texture of real survey DEMs (spectral slope 3.0)",
    "weak_nav": "demo survey and terrain with 5x the demo's DR drift: large search region for loop closures",
    "misnav": "demo survey and terrain whose DR errors are not constant: a heading-dependent compass deviation "
              "(0.3 deg) and a mis-modelled current turning once in 3 h (1 cm/s): no constant bias explains them",
    "glacial": "demo survey over a 500 m deep glacial shelf: subdued lineations (1.5 m, 120 m apart, elongated "
               "along 60 deg, near the revisit line's course) + sparse ploughmarks; 2.5x the demo's DR drift",
    "real_dem": "demo survey over real relief: a USGS land DEM (ridge-and-valley) shrunk 12x to 6.2 m cells and "
                "scaled to a 130 m deep low-relief shelf (0.6 m RMS) + decimetre micro-relief; window per seed",
    "noisy_mbes": "low_relief with twice the MBES range noise: a multibeam noisier than the verifier was measured at",
}


def preset_names() -> list[str]:
    return sorted(PRESETS)


def get_preset(name: str) -> SimConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown preset '{name}'; choose from {preset_names()}") from None


RANDOMIZED_SUFFIX = "+rand"


def mission_preset(name: str, seed: int) -> SimConfig:
    """The mission config of ``name`` for ``seed``: a preset, or ``PRESET+rand``: that preset with its depth,
    altitude, sonar, noise, roll, slope, directions and relief amplitudes drawn for this seed (sim/randomize.py):
    missions off the presets' grid, for evaluation on seabeds and sensors no family was measured on."""
    if name.endswith(RANDOMIZED_SUFFIX):
        return randomized(get_preset(name[:-len(RANDOMIZED_SUFFIX)]), seed)
    return get_preset(name)


def _merge(base: dict, over: Mapping[str, Any], prefix: str = "") -> dict:
    out = dict(base)
    for k, v in over.items():
        key = f"{prefix}{k}"
        if k not in out:
            raise ConfigError(f"unknown config key(s): {key}")
        if isinstance(out[k], dict):
            if not isinstance(v, Mapping):
                raise ConfigError(f"{key}: expected a mapping, got {v!r}")
            out[k] = _merge(out[k], v, key + ".")
        else:
            out[k] = v
    return out


def apply_overrides(cfg: SimConfig, overrides: Mapping[str, Any] | None) -> SimConfig:
    """``cfg`` with a nested dict of overrides applied (validated; unknown keys raise ConfigError)."""
    if not overrides:
        return cfg
    return from_dict(SimConfig, _merge(to_dict(cfg), overrides))


def parse_terrain_mix(spec: str) -> dict[str, Any]:
    """``'fractal,lineations:0.5'`` -> ``{'families': [...], 'weights': [...]}`` (weight defaults to 1)."""
    fams, weights = [], []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        name, _, w = item.partition(":")
        try:
            weight = float(w) if w else 1.0
        except ValueError:
            raise ConfigError(f"--terrain: bad weight in '{item}' (use NAME or NAME:WEIGHT)") from None
        fams.append(name.strip())
        weights.append(weight)
    if not fams:
        raise ConfigError("--terrain: no terrain family given")
    return {"families": fams, "weights": weights}


def with_terrain(cfg: SimConfig, spec: str) -> SimConfig:
    return apply_overrides(cfg, {"terrain": parse_terrain_mix(spec)})


def replace_section(cfg: SimConfig, **sections: Any) -> SimConfig:
    """``replace_section(cfg, survey=dict(num_lines=2))``: shallow per-section override (tests, scripts)."""
    out = {}
    for name, vals in sections.items():
        sec = getattr(cfg, name)
        out[name] = dataclasses.replace(sec, **vals) if isinstance(vals, dict) else vals
    return dataclasses.replace(cfg, **out)
