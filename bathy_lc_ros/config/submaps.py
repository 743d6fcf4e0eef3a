"""Submap builder settings (paper: 100 m radius cylinders of 8192 points)."""
from dataclasses import dataclass

from .base import param


@dataclass(frozen=True)
class SubmapConfig:
    spacing_m: float = param(50.0, min=1.0, help="start a new submap every this many metres of DR travel")
    radius_m: float = param(100.0, min=1.0, help="cylinder radius (xy) around the centre ping's vehicle position")
    window_m: float = param(100.0, min=0.0, help="pings within this DR travel before/after the centre ping contribute")
    num_points: int = param(8192, min=16, help="points per submap after downsampling (paper: 8192)")
    presample_points: int = param(16384, min=16, help="random subsample before the spatial downsampling "
                                  "(paper code: 30000 before FPS)")
    min_points: int = param(4096, min=1, help="fewer raw points than this within the cylinder -> no submap "
                            "(logged); between this and num_points the submap keeps every point and the network "
                            "resamples it to its input size (a sparse sonar: e.g. 156 beams at one ping a second "
                            "gave 8 k points, just under 8192; no preset's submap has fewer than 8192)")
    seed: int = param(0, min=0, help="seed of the random subsampling")
    downsample: str = param("grid_mean", help="after the random subsample: grid (one point per xy cell, spatially "
                            "even like FPS and ~13x faster: bench/results/pipeline.md), fps (farthest-point, as the "
                            "paper and the training crops), random, or grid_mean (the presample gridded, each "
                            "cell's mean within outlier_min_dz_m of its median: the sonar's noise averaged down; "
                            "with presample_points above the window's points, every point; see mean_noise_m: by "
                            "default a quiet sonar gets the plain grid)",
                            choices=("fps", "grid", "random", "grid_mean"))
    mean_noise_m: float = param(0.15, min=0.0, help="> 0, with downsample grid_mean: the window's sounding noise is "
                                "estimated (ingest/submaps.py sounding_noise) and each cell averages just enough "
                                "soundings, k = (noise / this)^2, to bring it down to this (the presample is k x "
                                "num_points, presample_points unused); k below mean_min_soundings: downsample grid "
                                "as it is. 0: every presampled sounding of the cell. 0.15 m is about the presets' "
                                "sonar, at which the verifier was calibrated (demo seed 2001: 0.16 / 0.18 / 0.22 m at "
                                "the 5th / 50th / 95th percentile of its windows, 13 of 152 averaged). Measured "
                                "(SIMULATION, results/grid_mean_wide, both at one commit, noisier "
                                "randomised sonars of 0.24-0.40 m): a better map than the plain grid on every run "
                                "that closed anything (sandwaves+rand 1 31.53 -> 8.19 m, real_dem+rand 0 9.84 -> "
                                "7.62, weak_nav+rand 0 11.22 -> 7.76, glacial+rand 0 17.03 -> 16.27), gross kept "
                                "closures 4 -> 3; nothing closed on flat+rand 0 or trench+rand 0 either way")
    mean_min_soundings: float = param(2.0, min=1.0, help="with mean_noise_m > 0: fewer soundings to average per "
                                      "cell than this and the submap is gridded (one sounding per cell)")
    outlier_neighbors: int = param(12, min=0, help="spike filter before downsampling (FPS favours outliers): "
                                   "compare each point's z with the median z of its k nearest xy neighbours (0 = off)")
    outlier_min_dz_m: float = param(3.0, min=0.0, help="spike filter: reject |z - median| above "
                                    "max(this, outlier_mad_factor * robust sigma of the neighbours)")
    outlier_mad_factor: float = param(4.0, min=0.0, help="spike filter: multiple of the neighbours' robust sigma")
