"""Configuration of the loop-closure detection core (candidates, matching, registration, consistency).

Defaults follow Tan et al. (ICRA 2023) where the paper or its public code gives a value
(see shared/reference/paper-parameters.md beside the repository); the rest are engineering choices, documented in ``help``.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import ConfigError, param


@dataclass(frozen=True)
class CandidateConfig:
    """Which earlier submaps a new submap is compared with (DR centre distance, temporal exclusion)."""

    search_radius_base_m: float = param(100.0, min=0.0, help="xy search radius around the new submap's DR centre "
                                        "with no drift (submap radius 100 m: centres < 100 m apart overlap well)")
    search_sigmas: float = param(3.0, min=0.0, help="extra radius: this many horizontal 1-sigma DR errors (the "
                                 "drift model of config/drift.py) over the travel between candidate and new submap")
    search_radius_max_m: float = param(300.0, min=0.0, help="cap on the grown search radius")
    exclude_last_k: int = param(10, min=0, help="never test the K most recently added submaps")
    exclude_travel_m: float = param(250.0, min=0.0, help="never test submaps less than this DR travel ago "
                                    "(consecutive submaps overlap trivially)")
    grid_cell_m: float = param(100.0, min=1e-3, help="cell size of the spatial hash grid over submap centres")

    def check(self) -> None:
        if self.search_radius_max_m < self.search_radius_base_m:
            raise ConfigError("candidates.search_radius_max_m must be >= search_radius_base_m")


@dataclass(frozen=True)
class MatchingConfig:
    """Keypoint selection and descriptor matching (paper: BF matcher with cross-check)."""

    # Keypoint candidates (central 73 %, FPS 512) are chosen by the embedder: see ModelConfig.
    mode: str = param("learned", choices=("learned", "none"), help="learned: the network's descriptor matches "
                      "pick and coarse-align the candidates; none: no front-end and no network, every candidate "
                      "(nearest DR centre first, up to max_registrations) is registered by GICP from the DR relative "
                      "pose and verified (needs verification.try_dr_prior); a pair_score callable given to the "
                      "detector can gate the candidates (evaluation: pss)")
    weight_quantile: float = param(0.7, min=0.0, max=1.0, help="keep keypoints whose weight is above this quantile "
                                   "(threshold: the lower of the two clouds' quantiles)")
    descriptor_threshold: float = param(0.3, min=0.0, help="max Euclidean distance between matched unit-norm "
                                        "descriptors. Paper: 0.1 for its net; measured on the shipped weights (tiny "
                                        "mission): true pairs median 0.31, random pairs median 1.3")
    cross_check: bool = param(True, help="mutual nearest neighbours only")
    depth_gate_m: float = param(2.0, min=0.0, help="reject matches whose absolute depths differ by more than this")
    min_matches: int = param(10, min=1, help="a candidate is a loop closure with at least this many matches. "
                             "Paper: 3 at its threshold; with 0.3, non-overlapping pairs reached 8 (tiny mission)")
    keep_multiple: bool = param(False, help="several closures per source (up to max_closures_per_source), not only "
                                "the first that verifies")
    max_closures_per_source: int = param(3, min=1, help="with keep_multiple: at most this many closures per source")
    max_registrations: int = param(3, min=1, help="candidates of one source registered and verified, in order of "
                                   "match count then DR distance, until one (or max_closures_per_source) verifies; "
                                   "the rest are not_best")
    prefer_strong: bool = param(True, help="while every closure a source found is weak (horizontal sigma above "
                                "verification.weak_closure_sigma_m), keep registering its ranked candidates (up to "
                                "max_registrations) and keep the strongest; the others become not_best. Measured "
                                "(SIMULATION, low_relief seed 1): the first to verify overlapped 0.26 (sigma 2.2 m, "
                                "2.8 m off), the next 0.87 (sigma 1.3 m)")
    retarget_min_gain_m: float = param(0.0, min=0.0, help="after a source's closure verified: an untried "
                                       "candidate whose centre the closure (chained through the DR between the two "
                                       "targets) puts at least this much nearer the source's centre overlaps it more; "
                                       "it is registered too and the smaller horizontal sigma stays; 0 = off. "
                                       "Measured at 15 m (SIMULATION, 15 family runs, docs/verification.md): 65 "
                                       "closures moved, their errors 46 -> 32 m / 22 -> 17 deg summed, but the "
                                       "back-end's ATE worse on 12 of 15 runs (sum 89 -> 95 m): off by default")
    retarget_max_travel_m: float = param(400.0, min=0.0, help="retarget: only targets within this DR travel of the "
                                         "closure's target (their relative DR is accurate)")
    dr_fallback_registrations: int = param(2, min=0, help="learned mode: when no candidate verified, this many "
                                           "of those not tried yet (nearest DR centre first; below min_matches: by "
                                           "GICP from the DR prior alone) are registered and verified the same way, "
                                           "so that the learned front-end does not lose a pair DR + GICP gets (low-"
                                           "relief seabed where the descriptors do not separate). Measured "
                                           "(SIMULATION, low_relief seed 0): 1 lost 2 of the 26 sources DR + GICP "
                                           "closed, one with a few matches, one ranked 7th by match count; 0 = off")


@dataclass(frozen=True)
class RegistrationConfig:
    """Coarse (RANSAC + SVD) and fine (GICP) registration, and the constraint covariance."""

    svd_max_matches: int = param(20, min=3, help="coarse SVD refit on the best N inlier matches (paper: 20)")
    ransac_iterations: int = param(1000, min=1, help="RANSAC minimal-sample (3-point) iterations (inlier ratios "
                                   "of 20-40 % are common: 1000 samples keep P(no clean sample) < 1e-3 at 20 %)")
    ransac_inlier_threshold_m: float = param(3.0, min=0.0, help="a match is an inlier if the transformed source "
                                             "keypoint lies within this distance of its target keypoint")
    ransac_min_inliers: int = param(3, min=3, help="reject the coarse alignment with fewer inliers")
    ransac_min_sample_area_m2: float = param(10.0, min=0.0, help="reject near-collinear samples: triangle area "
                                             "below this (both clouds)")
    max_rotation_from_prior_deg: float = param(20.0, min=0.0, max=180.0, help="reject a coarse alignment that "
                                               "rotates more than this away from the DR relative pose")
    backend: str = param("small_gicp", choices=("small_gicp", "open3d"), help="GICP implementation "
                         "(chosen by bench/bench_registration.py)")
    max_correspondence_distance_m: float = param(5.0, min=0.0, help="GICP max point-pair distance")
    max_iterations: int = param(150, min=1, help="GICP max iterations. On flat and trench seabed GICP creeps "
                                "for long before it converges (gicp_not_converged at 50). Measured (SIMULATION, "
                                "seed 0, 50 -> 150): flat recall kept 0.44 -> 0.56 (14 -> 18 kept, all within "
                                "2 m), trench 0.41 -> 0.47, sand waves 0.68 unchanged, no gross; the hard "
                                "families' pipeline time 1.3-1.9x, taken back by stall_chunk_iterations")
    stall_chunk_iterations: int = param(10, min=0, help="small_gicp: GICP runs in chunks of this many iterations "
                                        "and stops once a chunk moves less than the stall tolerances: it has settled "
                                        "(Levenberg-Marquardt rejecting every step, or oscillating at the mm level), "
                                        "which small_gicp's per-step test never calls converged; such a pose counts "
                                        "as converged. Measured (SIMULATION, demo seed 1): 21 of 89 hypotheses ran "
                                        "all 2 x 150 iterations this way, 23 of 26 s of GICP; 0 = one call")
    stall_translation_m: float = param(0.01, min=0.0, help="stall: a chunk's translation below this")
    stall_rotation_deg: float = param(0.01, min=0.0, help="stall: a chunk's rotation below this")
    voxel_m: float = param(1.0, min=0.0, help="voxel downsampling before GICP (0 = none)")
    num_neighbors: int = param(20, min=5, help="neighbours for the per-point covariance")
    num_threads: int = param(1, min=1, help="GICP threads (small_gicp)")
    rotation_epsilon_deg: float = param(0.1, min=0.0, help="convergence: last rotation step below this")
    translation_epsilon_m: float = param(1e-3, min=0.0, help="convergence: last translation step below this. "
                                         "Measured (SIMULATION), not adopted: 5 mm cut GICP's time by 14-39 % on "
                                         "recorded pairs at the same error to the truth, but over 10 family runs "
                                         "(5 families x seeds 0-1) kept 201 correct closures instead of 205 (flat "
                                         "18 / 16 -> 16 / 14) and the summed ATE rose from 65.6 to 70.5 m (flat "
                                         "seed 1 1.37 -> 4.97 m)")
    cov_floor_trans_m: float = param(0.1, min=0.0, help="covariance floor: std added (in quadrature) to x, y, z; "
                                     "GICP's Hessian ignores correlated errors and is over-confident")
    cov_floor_rot_deg: float = param(0.2, min=0.0, help="covariance floor: std added (in quadrature) to "
                                     "rotX, rotY, rotZ")


@dataclass(frozen=True)
class ConsistencyConfig:
    """The consistency RMS reported with closures and in the tables (the paper's Table II measure)."""

    measure: str = param("roman_singh", choices=("roman_singh", "grid"), help="roman_singh: Roman & Singh (2006), "
                         "3-D nearest-neighbour distances over neighbouring cells, the larger direction per cell, RMS "
                         "(the paper's measure); grid: RMS of per-cell mean-height differences (faster, cannot "
                         "resolve errors below ~0.25 m at 1-2 points per cell). The verification itself uses the "
                         "point-to-plane fit (verification/fit.py)")

    cell_m: float = param(2.0, min=1e-3, help="grid cell size in xy")
    min_points_per_cell: int = param(1, min=1, help="a cell counts for a cloud with at least this many points")
    require_improvement: bool = param(True, help="reject a closure whose point-to-plane fit cost after "
                                      "registration is not below the DR pose's (no_improvement)")


@dataclass(frozen=True)
class VerificationConfig:
    """What a registration must survive before it is published: the DR-uncertainty gate, a fit better than DR,
    no distinct alternative pose that fits nearly as well (ambiguity), enough constrained directions
    (degeneracy), and an honest covariance (see bathy_lc_ros/verification)."""

    dr_gate_level: float = param(0.999, min=0.5, max=0.999999, help="chi-square confidence of the DR gate: a "
                                 "closure whose T_target_source is further from the DR relative pose than this, "
                                 "under the drift model's DR covariance between the two submaps, is dr_implausible")
    dr_gate_distortion: bool = param(True, help="the DR gate also allows the error a rigid fit makes between two "
                                     "submaps sheared and stretched by DR (the distortion priors of "
                                     "distortion_prior_factor: a yaw about the overlap and a translation), once "
                                     "no hypothesis of the pair passed without it: DR bends submaps of different "
                                     "headings differently (e.g. a current shears opposite lines oppositely), so "
                                     "the best rigid fit can turn while the compass yaw is right")
    dr_scale_learning: bool = param(False, help="learn DR's real quality from the closures accepted so far "
                                    "(verification/drift.py DriftScale): once dr_scale_min_closures are in, the "
                                    "drift model's covariance of every later pair (the DR gate, the correlation "
                                    "search's reach, the candidate search when wider) is scaled so that their DR "
                                    "residuals (x, y, yaw) are chi-square; within dr_scale_min_sigma .. "
                                    "dr_scale_max_sigma (sigma factors). Not used onto prior maps")
    dr_scale_min_closures: int = param(5, min=1, help="closures before the learned DR scale is used")
    dr_scale_min_sigma: float = param(0.5, min=0.05, max=1.0, help="the learned DR sigma scale is at least this")
    dr_scale_max_sigma: float = param(3.0, min=1.0, max=20.0, help="the learned DR sigma scale is at most this")
    ransac_hypotheses: int = param(3, min=1, max=20, help="distinct RANSAC hypotheses refined by GICP (repetitive "
                                   "seabed gives several)")
    try_dr_prior: bool = param(True, help="also refine GICP from the DR relative pose (one more hypothesis)")
    fit_tau_m: float = param(1.0, min=0.01, help="fit cost: point-to-plane residuals truncated at this")
    fit_max_dist_m: float = param(3.0, min=0.1, help="fit cost: a source point overlaps the target when a target "
                                  "point is within this")
    min_overlap_fraction: float = param(0.1, min=0.0, max=1.0, help="fewer overlapping source points at the "
                                        "best pose than this fraction of the source -> too_few_overlap_cells")
    ambiguity: bool = param(True, help="test every accepted pose against distinct alternatives (other RANSAC "
                            "hypotheses, GICP from DR, terrain-correlation minima) that pass the DR gate")
    ambiguity_cost_ratio: float = param(1.5, min=1.0, help="ambiguous when a distinct alternative's fit cost is "
                                        "below this times the best one's")
    ambiguity_min_z: float = param(5.0, min=0.0, help="an alternative within ambiguity_cost_ratio is still no rival "
                                   "when it fits worse beyond chance: its per-point fit cost exceeds the best pose's, "
                                   "over the points both overlap, by this many cluster-robust standard errors "
                                   "(verification/fit.py fit_difference). On a flat, noisy seabed every pose's cost is "
                                   "mostly sensor noise, so no alternative reaches the ratio. Measured (SIMULATION, "
                                   "flat seed 0, trench seed 1): rivals 7-120 m off at ratios 1.2-1.5 and z 2-10 "
                                   "where the best pose was within 2 m (58 of 84 at z >= 5), z <= 3.8 where it was "
                                   "over 2.3 m off; sand waves up to 5.2 (the landscape tests still hold those); "
                                   "0 = the ratio alone")
    ambiguity_min_separation_m: float = param(3.0, min=0.0, help="an alternative is distinct when it is this far "
                                              "from the best pose and outside its published covariance (chi-square "
                                              "at dr_gate_level)")
    landscape_cell_m: float = param(2.0, min=0.1, help="grid cell of the terrain-correlation landscape")
    landscape_max_shift_m: float = param(100.0, min=0.0, help="largest shift searched (also bounded by 3 sigma of "
                                         "the DR uncertainty)")
    landscape_alternatives: int = param(4, min=0, max=10, help="landscape minima refined by GICP")
    fine_correspondence_distance_m: float = param(2.0, min=0.0, help="ambiguity test: GICP again from the best pose "
                                                  "with only this close correspondences; where it goes distinct, "
                                                  "it is a rival (a pose the wide radius's pull onto the target's "
                                                  "edges had carried along a weak direction). Measured (SIMULATION, "
                                                  "sand waves seed 2): a closure 8.6 m / 3.2 deg off went back to "
                                                  "1.2 m / 0.2 deg of the truth at 2 m. 0 = off")
    landscape_turns_deg: tuple[float, ...] = param(factory=lambda: (-2.0, -1.0, 1.0, 2.0), min=-10.0, max=10.0,
                                                   help="the ambiguity test also searches the landscape with the "
                                                   "source turned about the overlap by these yaws; its best "
                                                   "distinct, DR-plausible minima (landscape_alternatives more) "
                                                   "are GICP starts too: a basin a degree or two off the accepted "
                                                   "yaw has no minimum at that yaw (e.g. sand waves). Measured "
                                                   "(SIMULATION, see landscape_fine_refine). Empty = off")
    landscape_fine_refine: bool = param(True, help="the ambiguity test refines each landscape minimum by GICP at "
                                        "fine_correspondence_distance_m too (with the fine stage on): GICP's wide "
                                        "radius pulls the source towards more overlap, and along sand-wave crests "
                                        "that carries a start in the true basin back onto a wrong accepted pose, "
                                        "where it is no rival. Measured (SIMULATION, sandwaves+rand seed 0 with "
                                        "submaps.mean_noise_m 0.15): GICP from the truth slid 13-19 m to the "
                                        "published poses (overlap 767 -> 1412 points); at 2 m it stayed 2-6 m from "
                                        "the truth, fitting better than them (cost ratio 0.83-0.95)")
    searched_rival_cost_ratio: float = param(1.0, min=0.0, help="a rival the ambiguity test found from a turned "
                                             "landscape or at the fine radius (landscape_turns_deg, "
                                             "landscape_fine_refine: many more GICP starts, so more chance fits) "
                                             "counts when it fits within this times the best pose's cost (the "
                                             "others: ambiguity_cost_ratio). Measured (SIMULATION, offline on the "
                                             "offered closures of 3 recordings): at 1.0 such rivals flag 7 of 9 "
                                             "gross sand-wave closures and none of 41 within 2 m; at 1.5 they flag "
                                             "2 of those 41")
    fine_final_cost_ratio: float = param(1.1, min=0.0, help="coarse to fine: > 0 replaces the best pose by its "
                                         "GICP at fine_correspondence_distance_m when that converges, passes the DR "
                                         "gate, overlaps enough and fits within this times the wide pose's cost; "
                                         "the wide pose stays a hypothesis (a rival where distinct); 0 = the fine "
                                         "stage only tests ambiguity. Measured (SIMULATION, with "
                                         "distortion_min_mahalanobis2 4 and distortion_polish, results/"
                                         "distortion_gate): held-out seeds 3-4 of glacial, low relief and real_dem, "
                                         "kept closures within 2 m 128/144 -> 142/151, gross 3 -> 0, recall up on "
                                         "5 of 6; the corrected ATE worse on 5 of 6 (27.1 -> 35.3 m summed)")
    correlation_hypotheses: int = param(2, min=0, max=10, help="when no learned or DR hypothesis verified: GICP "
                                        "from this many more, the best peaks of a terrain-correlation search over "
                                        "the DR uncertainty (shifts within the landscape reach, turns within 3 "
                                        "sigma of the DR yaw; verification/landscape.py), then the same checks. "
                                        "Measured (SIMULATION, weak_nav seed 0): at 95-102 m DR error, where every "
                                        "learned match was wrong, the best peak lay 2-8 m / 1 deg from the truth. "
                                        "With it, a landscape minimum of the ambiguity test that fits better than "
                                        "the accepted pose replaces it (and is verified in turn); 0 = both off")
    correlation_min_contrast: float = param(3.0, min=1.0, help="GICP from a correlation peak only when the median "
                                            "cost of its landscape is this many times its own (no shift stands "
                                            "out otherwise). Measured (SIMULATION, positive pairs under DR): flat "
                                            "1.4-2.2, low relief 3.4-5.7, sand waves 8-23, the demo's relief 31-144")
    correlation_min_fit_overlap: float = param(0.2, min=0.0, max=1.0, help="a closure found by a terrain-"
                                               "correlation search (a correlation peak or a landscape minimum) must "
                                               "overlap this fraction of the fitted source points (else "
                                               "too_few_overlap_cells): over a small overlap the best of many peaks "
                                               "can be a chance fit. Measured (SIMULATION, paper seed 1): one at "
                                               "0.12 true overlap, 4.1 m off; the weak_nav and sand-wave ones "
                                               "0.22-0.56. So must one verified again under a chained prior "
                                               "(chain_prior: a second look)")
    correlation_max_yaw_deg: float = param(6.0, min=0.0, max=45.0, help="largest turn tried by the correlation "
                                           "search")
    correlation_yaw_step_deg: float = param(2.0, min=0.1, max=45.0, help="turn step of the correlation search")
    correlation_min_overlap: float = param(0.15, min=0.0, max=1.0, help="a correlation shift counts where this "
                                           "fraction of the smaller cloud's landscape cells overlap")
    landscape_ambiguity_ratio: float = param(1.2, min=0.0, help="ambiguous outright when a distinct, DR-plausible "
                                             "landscape minimum costs less than this times the best pose's "
                                             "(gridded heights; 0 = decide on the GICP-refined alternatives only)")
    min_effective_slope: float = param(0.035, min=0.0, max=1.0, help="a pose direction the seabed constrains "
                                       "less than this (effective slope relative to the vertical) is weak: its "
                                       "covariance is inflated to inflate_sigma_m (measured on the simulated "
                                       "families: flat and trench pairs 0.026-0.032, with errors up to 2-3 m; "
                                       "relief-rich pairs 0.045-0.11)")
    inflate_sigma_m: float = param(100.0, min=1.0, help="sigma given to weak directions (rotations: over the "
                                   "submap's RMS radius)")
    weak_sigma_scale: float = param(2.5, min=0.0, help="> 0: a registration whose weak directions all lie at or "
                                    "above inflate_below_slope keeps its data covariance, scaled by this (sigma) "
                                    "as a whole, instead of inflate_sigma_m; the degeneracy thresholds then decide "
                                    "(low relief still constrains the pose). Measured on the simulated families "
                                    "(SIMULATION): of the pairs with weak directions, those with a data sigma < 0.6 "
                                    "m (= 1.5 m / 2.5) were within 2 m on low_relief (62 of 62) and flat (40 of 41); "
                                    "on trench 17 of 18 (the other, 22 m along the axis, failed the later checks). "
                                    "0 = inflate every weak direction")
    inflate_below_slope: float = param(0.015, min=0.0, max=1.0, help="with weak_sigma_scale > 0: weak directions "
                                       "below this effective slope are still inflated to inflate_sigma_m (a safety "
                                       "net for relief-free seabed: below every slope seen on the simulated "
                                       "families, 0.025 lowest)")
    weak_ramp_slope: float = param(0.05, min=0.0, max=1.0, help="with weak_sigma_scale > 0: a registration whose "
                                   "weakest direction's slope lies between min_effective_slope and this is scaled "
                                   "too, from weak_sigma_scale down to 1 here (log-linear): no jump at the "
                                   "threshold. Measured (SIMULATION, low-relief repeat survey): 3 closures at "
                                   "slopes 0.035-0.036 had yaw errors of 1.0-1.5 deg at 2-3 sigma of their "
                                   "unscaled covariance; 0 = off")
    max_horizontal_sigma_m: float = param(2.5, min=0.01, help="degenerate: a horizontal direction of the "
                                          "published covariance (at the source submap origin) is less certain "
                                          "than this (flat seabed, along a crest or a trench, a small overlap far "
                                          "from the origin). Measured (SIMULATION, families seeds 0-2): the low-"
                                          "relief published sigmas sit at 1.3-2.4 m at the true pose (the weak-relief "
                                          "scale on the model error), so 1.5 m rejected most of them (recall 0.53-"
                                          "0.66); at 2.5 m their errors stay within 1.7 sigma (NEES <= 3)")
    weak_closure_sigma_m: float = param(1.5, min=0.01, help="a closure whose horizontal sigma exceeds this is weak: "
                                        "it must also be unique by weak_landscape_ratio")
    weak_landscape_ratio: float = param(2.0, min=0.0, help="a weak closure is ambiguous unless every distinct, "
                                        "DR-plausible minimum of the terrain-correlation landscape costs at least "
                                        "this times its pose's (none searched: DR pins it). Measured (SIMULATION, "
                                        "sand waves seeds 1-2): the two weak closures half a crest spacing off "
                                        "(9 m, 12 m) had ratios 1.22 / 1.54; low-relief ones mostly > 2")
    chain_prior: bool = param(True, help="a candidate the DR prior rejected is verified again under the prior "
                              "through a verified closure nearby (verification/chain.py: DR from the target to "
                              "that closure's target, the closure, DR from its source to this source), when that "
                              "is at most chain_max_sigma_fraction of DR's horizontal sigma: every gate, the "
                              "ambiguity test's plausible rivals and the search reach then use it, GICP starts from "
                              "it too. Only closures verified under DR's prior are chained through (no closure "
                              "chains on a chained one). Not used onto prior maps")
    chain_max_leg_m: float = param(1500.0, min=1.0, help="chain_prior: the closure chained through lies within "
                                   "this travel of the target and of the source")
    chain_max_sigma_fraction: float = param(0.5, min=0.0, max=1.0, help="chain_prior: used only when its "
                                            "horizontal sigma is at most this times DR's for the pair")
    chain_min_checks: int = param(3, min=0, help="chain_prior: used only once this many closures were checked "
                                  "against the prior chained through an earlier one (verification/chain.py): their "
                                  "residuals set the legs' sigma factor, so DR worse than its model widens the legs")
    chain_max_leg_sigma: float = param(10.0, min=1.0, help="chain_prior: the legs' checked sigma factor is at most "
                                       "this (at least 1: never tighter than the drift model)")
    max_yaw_sigma_deg: float = param(1.5, min=0.01, help="degenerate: the published yaw is less certain than this")
    resolution_min_z: float = param(0.0, min=0.0, help="> 0: unresolved: moved level along its weakest horizontal "
                                    "direction by each of resolution_shifts_m, both ways, the pose never fits worse "
                                    "by this many standard errors (3 is the measured setting), while across it it "
                                    "does (verification/resolution.py): a valley, where the local curvature is that "
                                    "of a noise dimple (glacial lineations, sand-wave crests). Off by default: "
                                    "precision for recall and map. Measured (SIMULATION, glacial seeds 0-2, ours, "
                                    "at 3): kept 70 -> 53, within 2 m / 2 deg 57 -> 49 (precision 0.81 -> 0.92), "
                                    "recall 0.81 / 0.44 / 0.53 -> 0.78 / 0.28 / 0.47, ATE 9.95 / 7.04 / 2.97 -> "
                                    "11.93 / 18.69 / 5.54 m: the map is better with the closures it rejects")
    resolution_shifts_m: tuple[float, ...] = param(factory=lambda: (1.0, 2.0, 3.0, 4.0, 6.0), min=0.01,
                                                   help="shifts tried by that test (m); not resolved within the "
                                                   "largest, the closure cannot be trusted to metres along the valley "
                                                   "and is rejected")
    distortion_length_m: float = param(100.0, min=0.0, help="model error of a rigid fit: DR drift over this "
                                       "length distorts each submap (about the submap radius)")
    distortion_factor: float = param(0.5, min=0.0, help="model error: sigma_trans = factor x drift.horizontal_"
                                     "fraction x distortion_length_m at the overlap centroid, sigma_yaw = factor x "
                                     "drift.horizontal_fraction (rad); calibrated by NEES")
    distortion_refine: bool = param(True, help="refine the accepted pose together with the along-track shear and "
                                    "stretch that DR course bias and DVL scale error give both submaps "
                                    "(verification/refine.py); the published pose is the undistorted one, except "
                                    "for a weak closure (sigma above weak_closure_sigma_m): its seabed cannot pin a "
                                    "shear either, and the rigid pose is published (SIMULATION, trench seed 0: a "
                                    "3.3-sigma shear had moved a 0.39 m closure 5.85 m along the trench)")
    distortion_prior_factor: float = param(2.0, min=0.0, help="prior sigmas of that refinement: shear = factor x "
                                           "drift.horizontal_fraction (rad), stretch = half of it")
    distortion_max_sigmas: float = param(5.0, min=0.0, help="a refinement whose shear or stretch lies beyond this "
                                         "many prior sigmas fits something else and is not used. Measured "
                                         "(SIMULATION, weak_nav: 5x the drift the model assumes): right ones at "
                                         "3.0-3.2 sigma of stretch; the current-sheared pair of "
                                         "test_detection_verify at 22")
    distortion_min_mahalanobis2: float = param(4.0, min=0.0, help="the refinement is used only where the (shear, "
                                               "stretch) it measures stand out of their data covariance (times "
                                               "distortion_sigma_scale^2) by more than this Mahalanobis^2; 0 = "
                                               "wherever it fits. Measured (SIMULATION, bench/distortion_"
                                               "refinement.py): on low relief, flat and real_dem (median 1.1-1.8) "
                                               "the refinement moved closures from 0.41 to 0.71-0.85 m mean error, "
                                               "at 4 with distortion_polish 0.41-0.43 m; weak_nav (median 187) "
                                               "unchanged")
    distortion_polish: bool = param(True, help="after a refinement is used, GICP between the two undistorted "
                                    "submaps from its pose at fine_correspondence_distance_m (the refinement's "
                                    "point-to-plane Gauss-Newton is rough along weak directions); kept where it "
                                    "converges and fits no worse")
    distortion_sigma_scale: float = param(3.0, min=1.0, max=100.0, help="the (shear, stretch) a refinement "
                                          "measures goes to the back-end (backend.distortion_bias) with its data "
                                          "covariance's sigmas times this: point-to-plane residuals are correlated "
                                          "and their Hessian over-confident. Measured (SIMULATION, low_relief seed 0 "
                                          "and flat seed 0, 43 closures, against the simulator's bias): errors 2.6-3.4 "
                                          "Hessian sigmas RMS")
    information_normals_k: int = param(0, min=0, max=128, help="> 0: the published covariance and the effective "
                                       "slopes use normals from this many neighbours, with the information their "
                                       "own noise adds taken out (errors in variables, noise from local quadrics, "
                                       "verification/information.py); 0: the fit surface's 12-neighbour normals as "
                                       "they are, with which every slope and sigma threshold here was measured. "
                                       "Measured (SIMULATION): at 12 the covariance at the true pose is about "
                                       "consistent at 1x and 2x MBES noise (horizontal NEES 1.5 / 1.8 of 2, vs 2.4 / "
                                       "8.4 off); with the slope thresholds as a safety net only (0.003) it keeps fewer "
                                       "closures, not better ones (noisy_mbes seed 0 at 941ad63: 15 kept, 13 within 2 m, "
                                       "ATE 5.85 m vs the default's 26 / 22 / 4.30 m; sandwaves+rand seed 0: 3 gross vs "
                                       "2): off (docs/verification.md, Known limit)")
    cluster_m: float = param(10.0, min=0.0, help="published covariance: cluster-robust (sandwich) over xy cells "
                             "of this size: residuals within a cell may be correlated (depth drift, tide, roll: a "
                             "smooth vertical misfit becomes a horizontal error over low slopes); 0 = independent")
    covariance_scale: float = param(1.0, min=1.0, help="multiplies the point-to-plane covariance (calibrated by "
                                    "NEES against ground truth on simulated missions)")

    def check(self) -> None:
        if self.resolution_min_z > 0 and not self.resolution_shifts_m:
            raise ConfigError("resolution_shifts_m: empty, but resolution_min_z > 0 needs at least one shift")


@dataclass(frozen=True)
class DetectionConfig:
    """All of the detector's settings."""

    candidates: CandidateConfig = param(factory=CandidateConfig)
    matching: MatchingConfig = param(factory=MatchingConfig)
    registration: RegistrationConfig = param(factory=RegistrationConfig)
    consistency: ConsistencyConfig = param(factory=ConsistencyConfig)
    verification: VerificationConfig = param(factory=VerificationConfig)
    seed: int = param(0, min=0, help="RANSAC seed (combined with the submap ids: deterministic per pair)")

    def check(self) -> None:
        if self.matching.mode == "none" and not self.verification.try_dr_prior:
            raise ConfigError("detection.matching.mode none registers from the DR prior only: it needs "
                              "detection.verification.try_dr_prior true")
