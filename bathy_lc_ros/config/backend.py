"""Back-end (pose-graph) configuration. Sigmas are 1-sigma; angles in degrees. The DR factors' noise comes from the
shared drift model (config/drift.py), the same one the detector's search radius and DR gate use."""
from __future__ import annotations

from dataclasses import dataclass

from .base import ConfigError, param


@dataclass(frozen=True)
class BackendConfig:
    """Pose-graph back-end (iSAM2 over one Pose3 per submap)."""

    prior_sigma_trans_m: float = param(1e-3, min=1e-9, max=10.0,
                                       help="Prior sigma (x, y, z) pinning the first submap to odom, m.")
    prior_sigma_rot_deg: float = param(1e-3, min=1e-9, max=10.0,
                                       help="Prior sigma (roll, pitch, yaw) of the first submap, deg.")
    robust_kernel: str = param("cauchy", choices=("cauchy", "huber", "none"),
                               help="M-estimator wrapped around loop-closure factors.")
    robust_param: float = param(1.0, min=1e-3, max=100.0,
                                help="Robust kernel width in whitened (Mahalanobis) units.")
    relinearize_threshold: float = param(
        1e-4, min=0.0, max=1.0, help="iSAM2 relinearisation threshold (tangent delta); 1e-4 keeps it = batch LM.")
    factorization: str = param("QR", choices=("QR", "CHOLESKY"), help="iSAM2 linear solver: QR (robust; "
                               "Cholesky hit 'indeterminant linear system' on the paper-scale mission and dropped 29 "
                               "correct closures, test/test_backend.py) or CHOLESKY (gtsam's default, ~25 % faster)")
    relinearize_skip: int = param(1, min=1, max=100,
                                  help="iSAM2 checks relinearisation every N updates.")
    iterations_per_closure: int = param(20, min=1, max=100,
                                        help="Max iSAM2 update() calls per closure (stops once nothing relinearises).")
    min_closure_sigma_trans_m: float = param(0.01, min=1e-6, max=10.0,
                                             help="Floor on loop-closure translation sigmas, m.")
    min_closure_sigma_rot_deg: float = param(0.01, min=1e-6, max=10.0,
                                             help="Floor on loop-closure rotation sigmas, deg.")

    dr_bias: bool = param(True, help="Estimate one DR bias per mission in the graph (DVL scale factor, course bias, "
                          "constant drift; backend/dr_bias.py): loop closures then correct the whole mission's "
                          "systematic DR error, not only the segments between their ends. false = random-walk DR "
                          "factors only.")
    dr_bias_correlation_s: float = param(0.0, min=0.0, max=1e6, help="DR bias correlation time, s: 0 = one "
                                         "constant bias per mission; > 0 = a first-order Gauss-Markov bias (a "
                                         "variable per quarter of it, backend/dr_bias.py), so closures in one part "
                                         "of a mission correct the bias there and their estimate fades with time "
                                         "away from them instead of scaling the whole mission. Measured "
                                         "(SIMULATION, closures of default runs replayed): the constant bias is "
                                         "best even where the DR errors are not constant (misnav seeds 0-2: ATE "
                                         "6.1 / 4.3 / 5.9 m; tau 3600 s 6.7 / 4.6 / 6.5; 1200 s 7.6 / 5.5 / 7.0; "
                                         "no bias 10.2 / 8.8 / 9.1), and on noisy_mbes seed 0 (4.3; 4.6; 5.5; 8.2)")
    dr_bias_scale_sigma: float = param(0.01, min=1e-6, max=0.5, help="DR bias prior: DVL scale factor sigma "
                                       "(0.01 = 1 %; DVL scale errors are typically 0.1-1 %).")
    dr_bias_course_sigma_deg: float = param(1.0, min=1e-4, max=30.0, help="DR bias prior: course bias sigma, deg "
                                            "(looser priors let a closure 20 m off between distant submaps into the "
                                            "graph, test/test_backend.py).")
    dr_residual_fraction: float = param(0.1, min=1e-3, max=1.0, help="With dr_bias on: this mission's DR "
                                        "factors' horizontal translation sigma is the drift model's times this, the random "
                                        "part of the DR error once its bias is estimated (the heading walk stays "
                                        "whole; the drift model itself bounds the whole DR error: the detector's DR "
                                        "gate and PCM keep it; a joint prior map's chain keeps the whole walk). Measured (SIMULATION, bench/backend_replay.py, the "
                                        "closures of 15 runs of 8 presets under the detector's defaults): ATE 120.2 "
                                        "-> 88.5 m summed, better on 14 of 15 (glacial seed 2 5.3 -> 7.9 m), every "
                                        "closure kept; with the closures of the detector before the distortion "
                                        "gate (rigid, less accurate) it was worse (38.8 -> 48.3 m on 13). 1 = the "
                                        "drift model's.")
    distortion_bias: str = param("course", choices=("off", "course", "course_scale"), help="With a constant "
                                 "dr_bias: a closure whose submaps' along-track DR distortion the verifier "
                                 "measured (detection.verification.distortion_refine) also measures the DR course "
                                 "bias (the shear) and scale error (the stretch) DR put into both submaps, plus the "
                                 "DR drift's share, which depends on both submaps' headings (dr_bias.py "
                                 "distortion_drift_gain): a factor on the bias that stands and falls with the "
                                 "closure. Relative poses alone cannot see them (they turn and stretch the whole DR "
                                 "trajectory about its start, which leaves every revisit consistent). Measured "
                                 "(SIMULATION, bench/backend_replay.py, results/backend_course: the closures of 22 "
                                 "runs of 9 presets, 7 of them held out): course 126.9 -> 107.8 m summed against off, "
                                 "better on 14 of 22, the worst run 12.7 -> 10.8 m, but up to 2.2x on runs that were "
                                 "already good (real_dem seed 2 1.7 -> 3.8 m); course_scale: the stretch is biased on "
                                 "flat seabed. off = neither. The /loop_closures message carries the measurement "
                                 "(bathy_lc_msgs 0.3.0).")
    distortion_bias_systematic_deg: float = param(0.15, min=0.0, max=5.0, help="With distortion_bias: the "
                                                  "sigma of an error every shear measurement of a mission shares, "
                                                  "deg (one variable per mission under this prior): the relief "
                                                  "weights how the two submaps' differing distortions fold into the "
                                                  "fit (test_verification_registration), alike for a mission's "
                                                  "closures, so many do not average it away. Measured (SIMULATION, "
                                                  "the closures of 13 runs with >= 17 measurements, against the "
                                                  "simulator's bias and drift): 0.13 deg RMS of the per-run mean "
                                                  "error beyond its noise. 0 = none (independent measurements).")
    distortion_bias_systematic_scale: float = param(0.0015, min=0.0, max=0.05, help="The same for the stretch "
                                                    "(course_scale): 0.0015 = 0.15 % (measured 0.13 %).")
    distortion_bias_min_closures: int = param(5, min=1, max=1000, help="With distortion_bias: the closures' "
                                              "distortion measurements enter the graph only while at least this "
                                              "many closures in it carry one (fewer: none of them). They rotate "
                                              "the whole mission about its start, and a few, often one place seen "
                                              "by neighbouring sources, cannot tell a constant course bias from a "
                                              "local heading excursion or the relief's bias there. Measured "
                                              "(SIMULATION, low_relief+rand seed 2, 2 closures, shear -0.8 / -1.1 "
                                              "deg where the vehicle's bias was +0.4): ATE 12.96 (DR) -> 20.02 m "
                                              "with them, 6.57 m without.")
    dr_bias_drift_sigma_mps: float = param(0.01, min=1e-6, max=2.0, help="DR bias prior: constant position drift "
                                           "sigma per horizontal axis, m/s.")
    dr_scale_learning: bool = param(True, help="Learn DR's real quality from the closures (backend/dr_scale.py): "
                                    "while their DR residuals (x, y, yaw) stay within what their own covariances "
                                    "explain (dr_scale_max_evidence), this mission's DR random walk and DR bias prior "
                                    "get the maximum-likelihood sigma factors the residuals support "
                                    "(verification/drift.py fit_dr_scales, within dr_scale_min_sigma .. "
                                    "dr_scale_max_sigma) and the graph is rebuilt. A drift model set for a worse "
                                    "navigation suite than the vehicle's otherwise lets closures a metre off bend a "
                                    "DR that was better than them, and the DR bias extrapolates that over the "
                                    "mission (SIMULATION, sand waves under a 0.2x DR: ATE 1.6-1.9 m -> 4.7-7.0 m; "
                                    "learned: 0.9-2.2 m, replayed). PCM and the detector keep the model. false = "
                                    "the drift model as configured, always.")
    dr_scale_min_closures: int = param(5, min=1, max=1000, help="Closures (the PCM set's, within this mission) "
                                       "before the DR scales are learned (1 until then).")
    dr_scale_min_sigma: float = param(0.1, min=0.01, max=1.0, help="The learned DR sigma factors (random walk, bias) "
                                      "are at least this.")
    dr_scale_max_sigma: float = param(1.0, min=1.0, max=20.0, help="The learned DR sigma factors are at most this "
                                      "(1: the back-end only ever trusts DR more than the model, never less).")
    dr_scale_max_evidence: float = param(3.0, min=0.0, help="The learned DR scale is used only while the closures' "
                                         "DR residuals are within this many times what their own covariances explain "
                                         "(median Mahalanobis² over its chi-square median): DR is then as good as the "
                                         "closures can tell. Where they show DR errors clearly above their noise, the "
                                         "drift model stays as configured (a random walk and a constant bias do not "
                                         "describe a heading random walk; tightened, the graph under-corrects it). "
                                         "Measured (SIMULATION): sand waves under a 0.2x DR 0.5-2.0; the demo's DR on "
                                         "low relief and flat seabed 8-44")
    dr_scale_rebuild_ratio: float = param(1.25, min=1.01, max=10.0, help="The graph is rebuilt with a newly learned "
                                          "DR scale once it differs from the one in force by more than this factor.")

    pcm: bool = param(True, help="Pairwise consistency maximisation: only the largest set of mutually consistent "
                      "closures (DR cycle test) goes into the graph; the others wait in the pool and come in if "
                      "their set becomes the largest (Mangelson et al., ICRA 2018).")
    pcm_level: float = param(0.999, min=0.5, max=0.999999, help="PCM: two closures are consistent when the "
                             "Mahalanobis² of their DR cycle is below the chi-square(6) quantile at this level.")
    gate: bool = param(True, help="Chi-square gate against the current estimate: a closure of the PCM set goes "
                       "in only if it agrees with the graph's relative pose and its joint marginal covariance; "
                       "held-out ones are gated again whenever the graph's closures change.")
    gate_level: float = param(0.999, min=0.5, max=0.999999, help="Gate: chi-square(6) quantile level for the "
                              "closure against the current estimate.")
    gate_informed_ratio: float = param(0.5, min=0.0, max=1.0, help="The gate applies where the closures in the "
                                       "graph have brought the translation variance of the closure's relative pose "
                                       "below this fraction of the DR-only one (its x, y times dr_residual_fraction, as "
                                       "the graph's DR factors have it); a relative pose known from DR alone "
                                       "is left to the detector's DR gate and PCM (0: never gate, 1: always).")
    self_check: bool = param(True, help="After closures enter the graph, compare the corrected map's self-consistency "
                             "(gridded heights of every overlapping pair of submaps from different passes) with the "
                             "DR map's; when it is worse, roll back the newest closures (reason map_inconsistent).")
    self_check_rel_tol: float = param(0.3, min=0.0, max=1.0, help="Self-check: worse means the corrected map's mean "
                                      "pair RMS exceeds the DR map's by more than this fraction plus the absolute "
                                      "tolerance (loose: on periodic seabed a DR map can look consistent by chance, "
                                      "and 5 % rolled back correct closures on the sandwaves preset).")
    self_check_abs_tol_m: float = param(0.05, min=0.0, max=10.0, help="Self-check: absolute tolerance, m.")
    self_check_cell_m: float = param(2.0, min=0.1, max=50.0, help="Self-check: height grid cell, m.")

    def check(self) -> None:
        if 0.0 < self.dr_bias_correlation_s < 60.0:
            raise ConfigError(f"dr_bias_correlation_s: {self.dr_bias_correlation_s:g} s would add a bias variable "
                              f"every quarter of it; use 0 (constant) or >= 60 s")
