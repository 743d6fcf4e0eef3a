"""Domain randomisation of a simulated mission: depth, altitude, sonar, noise, motion and terrain scales.

Training on missions of one seabed depth, one sonar and one amplitude per terrain family teaches the network
that simulator's constants (the depth encoding alone sees the absolute depth). ``randomized(cfg, seed)`` draws
one mission's variant from the ranges of :class:`RandomizationConfig` (the defaults span the AUV surveys the
issue names: 20-3000 m deep, 128-512 beams, 90-150 deg swath); the same seed gives the same variant.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..config.base import ConfigError, param
from ..config.sim import SimConfig

# terrain amplitude fields scaled together by one factor per family
_AMPLITUDES = {
    "fractal": ("fractal_rms_m",),
    "lineations": ("lineation_amplitude_m",),
    "ploughmarks": ("ploughmark_depth_m", "ploughmark_berm_m"),
    "sandwaves": ("sandwave_amplitude_m", "megaripple_amplitude_m"),
    "ridges": ("ridge_height_m",),
    "boulders": ("boulder_height_m",),
    "plain": ("plain_rms_m",),
}
_DIRECTIONS = ("regional_slope_dir_deg", "lineation_direction_deg", "sandwave_direction_deg",
               "trench_direction_deg", "pipeline_direction_deg")


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges (uniform unless said) from which each training mission draws its own variant."""

    enabled: bool = param(False, help="randomise every training mission (seeded by its mission seed)")
    depth_m: tuple[float, float] = param((20.0, 3000.0), min=10.0, max=6000.0,
                                         help="mean seabed depth, log-uniform")
    altitude_m: tuple[float, float] = param((30.0, 100.0), min=10.0, max=100.0,
                                            help="survey altitude (capped at 0.7 x depth)")
    num_beams: tuple[int, int] = param((128, 512), min=16, max=1024, help="beams per ping")
    swath_deg: tuple[float, float] = param((90.0, 150.0), min=20.0, max=150.0, help="swath opening")
    range_noise_m: tuple[float, float] = param((0.02, 0.2), min=0.0, max=10.0, help="range noise at zero range")
    range_noise_frac: tuple[float, float] = param((0.0005, 0.003), min=0.0, max=0.1, help="range noise per metre")
    dropout_prob: tuple[float, float] = param((0.0, 0.1), min=0.0, max=0.9, help="beam dropout probability")
    outlier_prob: tuple[float, float] = param((0.0, 0.03), min=0.0, max=0.5, help="gross outlier probability")
    roll_amplitude_deg: tuple[float, float] = param((0.3, 4.0), min=0.0, max=10.0, help="vehicle roll amplitude")
    regional_slope_deg: tuple[float, float] = param((0.0, 3.0), min=0.0, max=10.0, help="regional seabed slope")
    amplitude_scale: tuple[float, float] = param((0.4, 2.5), min=0.01, max=10.0,
                                                 help="per-family relief amplitude factor, log-uniform")
    random_directions: bool = param(True, help="random line heading, slope and feature directions")
    min_depth_m: float = param(5.0, min=0.0, max=100.0, help="the vehicle's depth envelope (survey.min_depth_m): "
                               "over a shoal of the drawn relief it holds this depth, keeping at least half its "
                               "altitude, instead of the draw being unflyable; a seabed too shallow even for that "
                               "is lowered (survey.deepen_shoals)")

    def check(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and (len(v) != 2 or v[0] > v[1]):
                raise ConfigError(f"randomize.{f.name}: expected [low, high] with low <= high, got {list(v)}")


def randomized(cfg: SimConfig, seed: int, rc: RandomizationConfig | None = None) -> SimConfig:
    """``cfg`` with depth, altitude, sonar, noise, roll, slope, directions and relief amplitudes drawn."""
    rc = rc or RandomizationConfig()
    rng = np.random.default_rng([int(seed), 0x5EAB])
    u = lambda lo_hi: float(rng.uniform(*lo_hi))
    logu = lambda lo_hi: float(math.exp(rng.uniform(math.log(lo_hi[0]), math.log(lo_hi[1]))))
    depth = logu(rc.depth_m)
    altitude = min(u(rc.altitude_m), 0.7 * depth)
    terrain = {"mean_depth_m": depth, "regional_slope_deg": u(rc.regional_slope_deg)}
    for fam, fields in _AMPLITUDES.items():
        k = logu(rc.amplitude_scale)
        for name in fields:
            terrain[name] = getattr(cfg.terrain, name) * k
    if rc.random_directions:
        terrain.update({name: u((0.0, 360.0)) for name in _DIRECTIONS})
    mbes = {"num_beams": int(rng.integers(rc.num_beams[0], rc.num_beams[1] + 1)), "swath_deg": u(rc.swath_deg),
            "range_noise_m": u(rc.range_noise_m), "range_noise_frac": u(rc.range_noise_frac),
            "dropout_prob": u(rc.dropout_prob), "outlier_prob": u(rc.outlier_prob),
            "max_range_m": max(cfg.mbes.max_range_m, 3.0 * altitude)}
    survey = {"mode": "altitude", "altitude_m": altitude, "roll_amplitude_deg": u(rc.roll_amplitude_deg),
              "min_depth_m": rc.min_depth_m, "min_altitude_m": max(5.0, 0.5 * altitude),  # over a shoal: hold depth
              "deepen_shoals": True}  # a shoal too shallow even for that: the seabed is lowered
    if rc.random_directions:
        survey["line_heading_deg"] = u((0.0, 360.0))
    k = logu(rc.amplitude_scale)  # drawn last, so the draws above stay those of the missions before 'dem' existed
    if cfg.terrain.dem_rms_m > 0:  # a DEM keeps its orientation: turned, it would need a larger grid
        terrain["dem_rms_m"] = cfg.terrain.dem_rms_m * k
    return dataclasses.replace(
        cfg, name=f"{cfg.name}+rand{seed}",
        terrain=dataclasses.replace(cfg.terrain, **terrain),
        survey=dataclasses.replace(cfg.survey, **survey),
        mbes=dataclasses.replace(cfg.mbes, **mbes))
