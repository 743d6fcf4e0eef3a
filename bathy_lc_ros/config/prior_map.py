"""Prior maps: earlier missions' output bags this mission closes loops onto (`--prior-map`, node `prior_map.*`)."""
from dataclasses import dataclass

from .base import ConfigError, param


@dataclass(frozen=True)
class PriorMapConfig:
    bags: tuple[str, ...] = param(factory=tuple, help="output bags of earlier missions (`bathy-lc process`) whose "
                                  "submaps, at their corrected poses, this mission closes loops onto; their poses "
                                  "are held fixed and this mission is corrected onto them")
    offset_m: float = param(20.0, min=0.0, max=100000.0, help="bound on the unknown horizontal offset between this "
                            "mission's odom frame and the prior maps' map frame (m), read as 2 sigma per axis. Both "
                            "frames start at a surface GNSS fix before the dive (a few m) plus the drift of the "
                            "descent: 20 m by default; raise it when the fixes may be far off")
    poses: str = param("joint", choices=("joint", "fixed"), help="`joint`: the prior missions' graphs (their DR "
                       "and closures, from their output bags) are optimised together with this one, so a prior map "
                       "worse than this mission's DR is corrected by it instead of bending it; `fixed`: the prior "
                       "maps' corrected poses are held by tight priors (pose_sigma_m / pose_sigma_deg)")
    yaw_sigma_deg: float = param(1.0, min=0.0, max=180.0, help="1-sigma heading offset between the frames (deg): "
                                 "the compass / INS alignment of each dive")
    depth_sigma_m: float = param(1.0, min=0.0, help="1-sigma depth offset between the frames (m): pressure sensor "
                                 "and tide")
    pose_sigma_m: float = param(0.05, min=1e-6, help="`fixed`: prior-map submap poses are held by priors this tight "
                                "(m); `joint`: the first submap of each prior map")
    pose_sigma_deg: float = param(0.05, min=1e-6, help="... and this tight in rotation (deg)")
    max_sigma_m: float = param(0.7, min=0.0, help="a closure onto a prior map must be known this well (1-sigma, m) in "
                               "every horizontal direction (within the mission: verification.max_horizontal_sigma_m). "
                               "The prior map is held fixed, so a closure's error goes straight into this mission's "
                               "map; 0.7 m puts 3 sigma within the 2 m a closure may be off, and a prior map offers "
                               "many candidates, so the weakly constrained ones are not needed")
    anchor_closures: int = param(2, min=1, help="the detector trusts its relocalisation onto the prior map (and "
                                 "shrinks the search from the offset bound to the estimate's uncertainty) once "
                                 "this many closures onto it from different submaps agree")

    def check(self) -> None:
        for i, b in enumerate(self.bags):
            if not b.strip():
                raise ConfigError(f"bags[{i}]: empty path")
