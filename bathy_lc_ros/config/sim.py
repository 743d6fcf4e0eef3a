"""Mission-simulator configuration (``bathy-lc simulate``): terrain, survey, MBES and dead reckoning.

Units: metres, seconds, degrees (angles), ENU world. Headings/directions are ENU yaw in degrees
(0 = east, 90 = north). Presets (``bathy_lc_ros.sim.presets``) are :class:`SimConfig` instances; a YAML file
given with ``--config`` overrides a preset key by key (same nesting as :func:`bathy_lc_ros.config.base.to_dict`).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from .base import ConfigError, param

TERRAIN_FAMILIES = ("fractal", "lineations", "ploughmarks", "sandwaves", "ridges", "boulders", "plain", "trench",
                    "pipeline", "dem")


@dataclass(frozen=True)
class TerrainConfig:
    """Seabed height field: a base depth and a regional slope plus a weighted mix of terrain families.

    Each family is generated at its own natural amplitude (the ``*_m`` parameters below) and then multiplied
    by its weight; weight 0 or absence from ``families`` disables it. ``plain`` is a nearly flat, featureless
    seabed (decimetre relief only), the hard case for place recognition: use it alone. ``trench`` and ``pipeline``
    are one straight feature each (on their own a flat bed: degenerate along the axis), mix them with ``plain``;
    their axis passes ``*_offset_m`` beside the terrain centre and must cross the surveyed area (checked).
    """

    families: tuple[str, ...] = param(("fractal", "lineations", "ploughmarks", "ridges", "boulders"),
                                      help=f"Terrain families to mix, any of {list(TERRAIN_FAMILIES)}.")
    weights: tuple[float, ...] = param((), min=0.0, max=10.0,
                                       help="Weight per family (same order); empty = all 1.")
    resolution_m: float = param(1.0, min=0.1, max=1.0, help="Height-field grid spacing, m (<= 1 m).")
    margin_m: float = param(150.0, min=0.0, max=5000.0,
                            help="Extra terrain around the survey footprint (track +- swath half-width), m.")
    mean_depth_m: float = param(600.0, min=10.0, max=6000.0, help="Mean seabed depth (positive down), m.")
    regional_slope_deg: float = param(0.5, min=0.0, max=10.0, help="Large-scale planar slope of the seabed, deg.")
    regional_slope_dir_deg: float = param(30.0, min=-360.0, max=360.0,
                                          help="Direction in which the seabed deepens (ENU yaw), deg.")
    # fractal multi-octave relief (spectral synthesis)
    fractal_rms_m: float = param(4.0, min=0.0, max=100.0, help="RMS of the fractal relief, m.")
    fractal_beta: float = param(3.6, min=1.0, max=5.0,
                                help="Power-spectrum exponent P(k) ~ k^-beta (3 = Brownian-like seabed).")
    fractal_max_wavelength_m: float = param(1500.0, min=10.0, max=50000.0,
                                            help="Longest wavelength of the fractal (roll-off below this), m.")
    fractal_min_wavelength_m: float = param(6.0, min=1.0, max=1000.0,
                                            help="Shortest wavelength of the fractal, m.")
    # glacial lineations: elongated parallel ridges (mega-scale glacial lineations)
    lineation_amplitude_m: float = param(3.0, min=0.0, max=50.0, help="RMS height of the lineations, m.")
    lineation_wavelength_m: float = param(180.0, min=20.0, max=2000.0, help="Across-flow ridge spacing, m.")
    lineation_aspect: float = param(15.0, min=2.0, max=100.0, help="Along-flow / across-flow correlation ratio.")
    lineation_direction_deg: float = param(60.0, min=-360.0, max=360.0, help="Ice-flow direction (ENU yaw), deg.")
    # iceberg ploughmarks: curvilinear furrows with berms
    ploughmark_density_per_km2: float = param(6.0, min=0.0, max=200.0, help="Ploughmarks per km^2.")
    ploughmark_length_m: float = param(1200.0, min=50.0, max=20000.0, help="Mean ploughmark length, m.")
    ploughmark_width_m: float = param(40.0, min=5.0, max=500.0, help="Mean furrow width (berm to berm), m.")
    ploughmark_depth_m: float = param(4.0, min=0.0, max=50.0, help="Mean furrow depth, m.")
    ploughmark_berm_m: float = param(1.5, min=0.0, max=20.0, help="Mean berm height, m.")
    ploughmark_curvature_deg_per_100m: float = param(6.0, min=0.0, max=90.0,
                                                     help="Heading random-walk of a ploughmark, deg per sqrt(100 m).")
    # sand waves
    sandwave_amplitude_m: float = param(1.5, min=0.0, max=20.0, help="Sand-wave crest-to-trough half-height, m.")
    sandwave_wavelength_m: float = param(60.0, min=5.0, max=1000.0, help="Sand-wave wavelength, m.")
    sandwave_direction_deg: float = param(-20.0, min=-360.0, max=360.0,
                                          help="Direction of wave propagation (normal to the crests), deg.")
    sandwave_sinuosity_m: float = param(8.0, min=0.0, max=200.0, help="Crest-line meander amplitude, m.")
    sandwave_wavelength_jitter: float = param(0.0, min=0.0, max=0.5,
                                              help="Smooth spatial variation of the local sand-wave wavelength "
                                                   "(0.3 = +-30 %, ~2 sigma; correlation 5 wavelengths).")
    megaripple_amplitude_m: float = param(0.0, min=0.0, max=5.0,
                                          help="Megaripples on the sand waves: crest-to-trough half-height, m "
                                               "(0 = none).")
    megaripple_wavelength_m: float = param(8.0, min=2.0, max=100.0,
                                           help="Megaripple wavelength, m (direction within +-20 deg of the "
                                                "sand waves, patchy).")
    # ridges and escarpments
    ridge_density_per_km2: float = param(1.0, min=0.0, max=50.0, help="Ridges plus escarpments per km^2.")
    ridge_height_m: float = param(15.0, min=0.0, max=200.0, help="Mean ridge/escarpment height, m.")
    ridge_width_m: float = param(120.0, min=5.0, max=2000.0, help="Mean ridge width / escarpment ramp width, m.")
    # boulder fields
    boulder_density_per_km2: float = param(1500.0, min=0.0, max=200000.0,
                                           help="Boulders per km^2 inside boulder fields.")
    boulder_field_fraction: float = param(0.3, min=0.0, max=1.0, help="Fraction of the area covered by fields.")
    boulder_height_m: float = param(1.5, min=0.0, max=20.0, help="Mean boulder height, m.")
    boulder_radius_m: float = param(2.5, min=0.5, max=30.0, help="Mean boulder radius, m.")
    # featureless plain
    plain_rms_m: float = param(0.15, min=0.0, max=5.0, help="RMS micro-relief of the featureless plain, m.")
    # straight trench / channel (cosine cross-section, optional levees)
    trench_depth_m: float = param(3.0, min=0.0, max=100.0, help="Trench depth below the bed at its axis, m.")
    trench_width_m: float = param(30.0, min=2.0, max=2000.0,
                                  help="Trench width rim to rim, m (cosine profile: half-depth width = width / 2).")
    trench_direction_deg: float = param(45.0, min=-360.0, max=360.0,
                                        help="Direction of the trench axis (ENU yaw), deg.")
    trench_offset_m: float = param(0.0, min=-20000.0, max=20000.0,
                                   help="Offset of the trench axis from the terrain centre (to the axis' left), m.")
    trench_levee_m: float = param(0.3, min=0.0, max=20.0, help="Height of the levees along both rims, m.")
    # pipeline lying straight on the bed (optionally partly buried, in a scour trough)
    pipeline_diameter_m: float = param(1.0, min=0.1, max=5.0, help="Pipeline outer diameter, m.")
    pipeline_direction_deg: float = param(45.0, min=-360.0, max=360.0,
                                          help="Direction of the pipeline (ENU yaw), deg.")
    pipeline_offset_m: float = param(0.0, min=-20000.0, max=20000.0,
                                     help="Offset of the pipeline from the terrain centre (to its left), m.")
    pipeline_burial: float = param(0.0, min=0.0, max=1.0,
                                   help="Fraction of the diameter below the bed (0 = lying on it, 1 = buried).")
    pipeline_burial_variation: float = param(0.0, min=0.0, max=1.0,
                                             help="RMS along-pipe variation of the burial fraction (smooth, "
                                                  "correlation 30 m; clipped to 0..1).")
    pipeline_scour_m: float = param(0.0, min=0.0, max=5.0,
                                    help="Depth of the scour trough under and beside the pipe (~3 diameters wide), m.")
    # a gridded elevation model from a file (sim/terrain_dem.py: .asc, .npz, .npy)
    dem_path: str = param("", help="DEM file for the 'dem' family (.asc ESRI ASCII grid, .npz, .npy); empty = "
                          "the shipped real sample (bathy_lc_ros/data/dem/README.md).")
    dem_cell_m: float = param(0.0, min=0.0, max=10000.0, help="DEM grid spacing on the seabed, m; 0 = the file's "
                              "own (.asc cellsize, .npz cell_m). A smaller value shrinks the DEM.")
    dem_rms_m: float = param(0.0, min=0.0, max=1000.0, help="Scale the DEM's relief to this RMS over the terrain, "
                             "m (0 = as in the file).")
    dem_depths: bool = param(False, help="The DEM holds depths (positive down), not elevations.")
    dem_rotation_deg: float = param(0.0, min=-360.0, max=360.0, help="Turn the DEM on the seabed (ENU yaw), deg.")
    dem_window: str = param("centre", choices=("centre", "random"),
                            help="Where the terrain lies on the DEM: its centre, or a window drawn from the seed.")

    def check(self) -> None:
        bad = [f for f in self.families if f not in TERRAIN_FAMILIES]
        if bad:
            raise ConfigError(f"terrain.families: unknown {bad}; choose from {list(TERRAIN_FAMILIES)}")
        if not self.families:
            raise ConfigError("terrain.families: at least one family is needed")
        if self.weights and len(self.weights) != len(self.families):
            raise ConfigError(f"terrain.weights: {len(self.weights)} weights for {len(self.families)} families")
        if self.fractal_min_wavelength_m >= self.fractal_max_wavelength_m:
            raise ConfigError("terrain.fractal_min_wavelength_m must be below fractal_max_wavelength_m")
        if self.megaripple_amplitude_m > 0 and self.megaripple_wavelength_m >= self.sandwave_wavelength_m:
            raise ConfigError("terrain.megaripple_wavelength_m must be below sandwave_wavelength_m")

    def family_weights(self) -> dict[str, float]:
        w = self.weights or (1.0,) * len(self.families)
        out: dict[str, float] = {}
        for f, v in zip(self.families, w):
            out[f] = out.get(f, 0.0) + float(v)
        return out


@dataclass(frozen=True)
class SurveyConfig:
    """Lawn-mower survey plus revisit (crossing) lines, at constant speed; Dubins turns between lines.

    The vehicle starts at the world origin at the start of line 0, heading ``line_heading_deg``; lines are
    stacked to the left (``+90 deg``) of that heading, spaced ``swath_width * (1 - overlap)``. Revisit lines run
    through the surveyed rectangle at ``revisit_angle_deg`` to the lines, after the lawn-mower. A repeat survey
    (:class:`RepeatConfig`) shifts the whole plan across-track.
    """

    speed_mps: float = param(2.0, min=1.5, max=2.5, help="Vehicle speed over ground, m/s.")
    mode: str = param("altitude", choices=("altitude", "depth"), help="Constant altitude (terrain following) "
                      "or constant depth.")
    altitude_m: float = param(50.0, min=10.0, max=100.0, help="Altitude above the seabed (altitude mode), m.")
    depth_m: float = param(550.0, min=1.0, max=5990.0, help="Vehicle depth (depth mode), m.")
    min_altitude_m: float = param(20.0, min=5.0, max=100.0, help="Depth mode, or where altitude mode holds "
                                  "min_depth_m: error if the seabed is closer, m.")
    min_depth_m: float = param(0.0, min=0.0, max=1000.0, help="Altitude mode: the vehicle's depth envelope; where "
                               "following the seabed at altitude_m would bring it shallower than this, it holds "
                               "this depth (its altitude grows there), m. 0 = such a plan is an error.")
    deepen_shoals: bool = param(False, help="Altitude mode with min_depth_m: a seabed that rises along the track "
                                "above min_depth_m + min_altitude_m (too shallow to survey even at the envelope) "
                                "is lowered as a whole by the shortfall plus 1 m, instead of the plan being an "
                                "error (the domain randomiser's draws: a shallow depth with a steep slope or tall "
                                "relief becomes a deeper survey; the metadata's terrain.lowered_m says by how much).")
    follow_smoothing_m: float = param(40.0, min=1.0, max=1000.0,
                                      help="Altitude mode: Gaussian sigma of the followed seabed profile, m.")
    num_lines: int = param(4, min=1, max=200, help="Number of lawn-mower lines.")
    line_length_m: float = param(600.0, min=50.0, max=50000.0, help="Length of each lawn-mower line, m.")
    line_heading_deg: float = param(0.0, min=-360.0, max=360.0, help="Heading of line 0 (ENU yaw), deg.")
    overlap: float = param(0.3, min=0.0, max=0.9, help="Swath overlap fraction between adjacent lines.")
    line_spacing_m: float = param(0.0, min=0.0, max=5000.0,
                                  help="Line spacing, m; 0 = from the nominal swath width and the overlap.")
    turn_radius_m: float = param(40.0, min=5.0, max=2000.0, help="Minimum turn radius (Dubins turns), m.")
    num_revisit_lines: int = param(1, min=0, max=20, help="Crossing/revisit lines after the lawn-mower.")
    revisit_angle_deg: float = param(60.0, min=-180.0, max=180.0,
                                     help="Angle of the revisit lines to the lawn-mower lines, deg.")
    revisit_extension_m: float = param(100.0, min=0.0, max=5000.0,
                                       help="How far revisit lines extend beyond the surveyed rectangle, m.")
    revisit_spread: float = param(0.5, min=0.0, max=1.0,
                                  help="Several revisit lines: fraction of the rectangle they spread over.")
    odom_rate_hz: float = param(10.0, min=1.0, max=100.0, help="Rate of /gt/odom and /dr/odom, Hz.")
    roll_amplitude_deg: float = param(1.0, min=0.0, max=10.0, help="Roll oscillation amplitude, deg.")
    pitch_amplitude_deg: float = param(0.7, min=0.0, max=10.0, help="Pitch oscillation amplitude, deg.")
    roll_period_s: float = param(9.0, min=1.0, max=600.0, help="Roll oscillation period, s.")
    pitch_period_s: float = param(14.0, min=1.0, max=600.0, help="Pitch oscillation period, s.")
    yaw_amplitude_deg: float = param(0.3, min=0.0, max=10.0, help="Yaw (heading) oscillation about the course, deg.")
    start_time_s: float = param(1_700_000_000.0, min=0.0, max=4.0e9, help="Mission start (UNIX time), s.")


@dataclass(frozen=True)
class MbesConfig:
    """Kongsberg EM 2040-like multibeam: equiangular fan across-track, ray-cast on the height field.

    Sonar frame ``mbes_link``: same axes as base_link (x forward, y port, z up), mounted at ``lever_arm_m``
    (default 1 m forward, 0.5 m below base_link) with optional misalignment ``mount_rpy_deg``. Beam angle
    theta (port negative ... starboard positive) has direction (0, -sin theta, -cos theta): the fan points down.
    """

    num_beams: int = param(400, min=16, max=1024, help="Beams per ping (EM 2040: 256-512 per swath).")
    swath_deg: float = param(130.0, min=20.0, max=150.0, help="Total across-track opening, deg (120-140).")
    max_range_m: float = param(400.0, min=10.0, max=2000.0, help="Maximum slant range; farther = no return, m.")
    sound_speed_mps: float = param(1480.0, min=1400.0, max=1600.0, help="Sound speed (ping timing), m/s.")
    ping_overhead_s: float = param(0.05, min=0.0, max=5.0, help="Per-ping overhead added to the two-way time, s.")
    ping_decimation: int = param(1, min=1, max=100, help="Keep every N-th ping (speed/size).")
    lever_arm_m: tuple[float, float, float] = param((1.0, 0.0, -0.5), min=-20.0, max=20.0,
                                                    help="Sonar position in base_link (x, y, z), m.")
    mount_rpy_deg: tuple[float, float, float] = param((0.0, 0.0, 0.0), min=-180.0, max=180.0,
                                                      help="Sonar mounting roll, pitch, yaw in base_link, deg.")
    range_noise_m: float = param(0.05, min=0.0, max=10.0, help="Range noise sigma at zero range, m.")
    range_noise_frac: float = param(0.001, min=0.0, max=0.1, help="Range noise sigma per metre of range.")
    incidence_noise_gain: float = param(2.0, min=0.0, max=50.0,
                                        help="Range-proportional noise multiplied by (1 + gain * sin^2 incidence).")
    dropout_prob: float = param(0.01, min=0.0, max=0.9, help="Probability a beam returns nothing.")
    outer_dropout_prob: float = param(0.08, min=0.0, max=0.9,
                                      help="Extra dropout at the outermost beams (grows with |theta|^4).")
    outlier_prob: float = param(0.01, min=0.0, max=0.5, help="Probability a return is a gross outlier.")
    outlier_range_frac: tuple[float, float] = param((0.4, 1.5), min=0.0, max=5.0,
                                                    help="Outlier slant range = true range * U(lo, hi).")
    intensity: bool = param(True, help="Add an 'intensity' field (backscatter, dB).")
    march_min_step_m: float = param(0.5, min=0.01, max=10.0, help="Ray-march minimum step, m.")
    bisection_iterations: int = param(3, min=0, max=60,
                                      help="Bisections once a ray brackets the seabed (+3 false-position steps).")
    max_march_iterations: int = param(200, min=5, max=5000, help="Safety cap on ray-march iterations.")
    chunk_rays: int = param(400_000, min=1000, max=10_000_000, help="Rays ray-cast per vectorised batch.")


@dataclass(frozen=True)
class DrConfig:
    """INS/DVL dead reckoning integrated from the true velocity with biased, noisy sensors.

    DR starts exactly at the true pose (odom = world at mission start). Error model, per odometry sample:

    - course (direction in which velocity is integrated) = true course + ``heading_bias_deg`` (DVL-to-INS
      yaw misalignment / gyrocompass bias) + heading random walk;
    - reported DR yaw (orientation) = true yaw + the same random walk (the INS heading drifts from a correct
      start; the constant misalignment is not visible in the attitude);
    - DVL velocity = (1 + ``velocity_scale_error``) * true body velocity + white noise held per DVL sample,
      plus a constant world-frame velocity bias (mis-modelled current / water-track);
    - depth from a pressure sensor: linear drift + tide-like oscillation (zero at start) + white noise;
      roll/pitch: true + white noise (gravity-aided, no drift).

    A constant heading bias or scale error alone only rotates/scales the map about the start (a consistent map,
    but with position error growing with the distance from the start); the random walk and the velocity bias make
    revisit lines inconsistent with earlier lines (what loop closures correct).

    Errors that are not constant over a mission (zero by default; they break a back-end's constant-bias model):

    - a heading-dependent course error ``heading_deviation_deg`` * sin(true course + phase): the one-cycle
      deviation of a magnetic compass or a mis-calibrated DVL-to-INS alignment;
    - a mis-modelled tidal current: a world-frame velocity error of magnitude ``current_error_mps`` whose
      direction turns once per ``current_period_h`` (starting at ``current_phase_deg``, counter-clockwise).
    """

    enabled: bool = param(True, help="False = DR equals ground truth.")
    heading_bias_deg: float = param(0.3, min=-20.0, max=20.0,
                                    help="Constant course bias (DVL/INS yaw misalignment), deg.")
    heading_rw_deg_per_sqrt_h: float = param(0.5, min=0.0, max=20.0, help="Heading random walk, deg/sqrt(h).")
    velocity_scale_error: float = param(0.004, min=-0.2, max=0.2, help="DVL velocity scale error (0.004 = 0.4 %).")
    velocity_noise_mps: float = param(0.01, min=0.0, max=1.0, help="DVL white velocity noise per sample, m/s.")
    dvl_rate_hz: float = param(5.0, min=0.1, max=100.0, help="DVL sample rate (noise held per sample), Hz.")
    velocity_bias_mps: tuple[float, float] = param((0.002, -0.001), min=-1.0, max=1.0,
                                                   help="Constant world-frame (east, north) velocity bias, m/s.")
    heading_deviation_deg: float = param(0.0, min=0.0, max=20.0, help="Heading-dependent course error amplitude "
                                         "(compass deviation): deg * sin(course + heading_deviation_phase_deg).")
    heading_deviation_phase_deg: float = param(0.0, min=-360.0, max=360.0, help="Phase of the course deviation, deg.")
    current_error_mps: float = param(0.0, min=0.0, max=2.0, help="Mis-modelled tidal current: a world-frame "
                                     "velocity error of this magnitude turning once per current_period_h, m/s.")
    current_period_h: float = param(12.42, min=0.1, max=1000.0, help="Period of the current error's rotation, h.")
    current_phase_deg: float = param(0.0, min=-360.0, max=360.0, help="Direction of the current error at the "
                                     "mission start (ENU, counter-clockwise from east), deg.")
    depth_drift_m_per_h: float = param(0.05, min=-10.0, max=10.0, help="Pressure-depth linear drift, m/h.")
    tide_amplitude_m: float = param(0.3, min=0.0, max=10.0,
                                    help="Uncompensated tide in the pressure depth (sin, zero at start), m.")
    tide_period_h: float = param(12.42, min=0.1, max=100.0, help="Tide period, h.")
    depth_noise_m: float = param(0.03, min=0.0, max=5.0, help="Pressure-depth white noise, m.")
    attitude_noise_deg: float = param(0.02, min=0.0, max=5.0, help="Roll/pitch white noise, deg.")


@dataclass(frozen=True)
class RepeatConfig:
    """Repeat survey of an earlier simulated mission (same preset and overrides, seed ``of_seed``).

    Same terrain (the prior's terrain rng stream and extent: bit-identical heights), fresh motion / DR / MBES
    noise, the whole plan shifted ``line_offset_m`` to the left of the line heading, a start ``delay_days``
    after the prior's ``survey.start_time_s``, and DR starting ``start_error_m`` off the true start in direction
    ``start_error_heading_deg`` (a bad surface GPS fix). Ground truth stays in the prior's world frame; the
    ``odom`` frame's origin nominally coincides with it (DR error at the start = the start error).
    """

    of_seed: int = param(-1, min=-1, max=2**63 - 1, help="Seed of the prior mission; -1 = not a repeat.")
    line_offset_m: float = param(0.0, min=-5000.0, max=5000.0,
                                 help="Across-track shift of the whole plan, to the left of the line heading, m "
                                      "(|offset| <= terrain.margin_m).")
    start_error_m: float = param(0.0, min=0.0, max=10000.0, help="DR start position error (GPS fix), m.")
    start_error_heading_deg: float = param(30.0, min=-360.0, max=360.0,
                                           help="Direction of the DR start error (ENU yaw), deg.")
    delay_days: float = param(30.0, min=0.0, max=3650.0,
                              help="Start of the repeat after the prior mission's start, days.")

    @property
    def enabled(self) -> bool:
        return self.of_seed >= 0

    def check(self) -> None:
        if not self.enabled:
            changed = [f.name for f in fields(self) if f.name != "of_seed" and getattr(self, f.name) != f.default]
            if changed:
                raise ConfigError(f"{changed[0]}: only for a repeat survey (set repeat.of_seed to the prior "
                                  f"mission's seed)")


@dataclass(frozen=True)
class SimConfig:
    """A complete simulated mission."""

    name: str = param("custom", help="Mission/preset name (recorded in the sidecar).")
    terrain: TerrainConfig = param(factory=TerrainConfig, help="Seabed model.")
    survey: SurveyConfig = param(factory=SurveyConfig, help="Survey pattern and vehicle motion.")
    mbes: MbesConfig = param(factory=MbesConfig, help="Multibeam echosounder.")
    dr: DrConfig = param(factory=DrConfig, help="Dead-reckoning error model.")
    repeat: RepeatConfig = param(factory=RepeatConfig, help="Repeat survey of an earlier mission (off by default).")

    def check(self) -> None:
        rp = self.repeat
        if rp.enabled and abs(rp.line_offset_m) > self.terrain.margin_m:
            raise ConfigError(f"repeat.line_offset_m: {rp.line_offset_m:g} m is more than terrain.margin_m "
                              f"({self.terrain.margin_m:g} m): the shifted lines would leave the prior "
                              f"mission's terrain")
