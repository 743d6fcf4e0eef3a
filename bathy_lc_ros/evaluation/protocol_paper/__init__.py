"""The paper's test protocol (Tan et al. 2023, Sec. IV-A and IV-C) on a simulated mission with ground truth.

Test set: target clouds cropped every ``target_every_pings`` pings along the revisit line(s); for each, one
random source cloud from the first pass (centres every ``source_every_pings`` pings, before the first revisit
ping and at least ``min_travel_separation_m`` of DR travel before the target) whose DR centre lies
``[min, max]`` m away (paper: 20-70 m) → positive pairs (kept when the clouds truly overlap in GT); as many
random negative pairs with no GT overlap, drawn among these clouds first. Clouds are cut like submaps:
DR-georeferenced pings within ``submaps.window_m`` of DR travel of the centre ping, within ``submaps.radius_m``
(xy) of its DR position, downsampled to ``submaps.num_points`` with :func:`bathy_lc_ros.ingest.submaps.downsample`;
the cloud frame is the DR pose of base_link at the centre ping.

Methods: ``ours`` (embed each cloud once, match_features, accepted with >= min_matches; RANSAC + SVD coarse
(plain SVD on the best matches if RANSAC fails), then GICP), ``bow`` (Suresh et al. 2020: Harris 3D + SHOT +
BoW cosine similarity; SHOT mutual-NN matches for RANSAC + SVD, then GICP), ``fpfh`` (FPFH + open3d RANSAC,
then GICP), ``dr`` (accepted when the DR centres lie within the detector's base search radius; no registration,
its "GICP" column is GICP started from DR), ``dr_gicp`` (no front-end: the detector's verification of GICP from
DR decides), ``pss`` (Jung et al. 2025 structural similarity of the DR-placed clouds, then GICP from DR). Each
detecting method has a score and an operating point: PR curve, average precision, recall at precision 1.00. Per method: the
confusion matrix, a PR curve over its score, over its true positives the average consistency RMS with DR
poses, after the method's coarse registration and after GICP, pose errors against GT, and runtimes per pair.
Registration runs on every positive pair (so methods can be compared over the same pairs, e.g. ours' true
positives as in the paper's Table III); a coarse result that rotates more than
``registration.max_rotation_from_prior_deg`` from DR is rejected like the detector does, and a failed
registration keeps the DR pose (status ``*_kept_dr``), GICP then starting from DR. After verification (``ours``,
``dr_gicp``): every detected pair, positive or negative, goes through the online detector's verification
(detection/verify.py under the drift model's DR covariance); what it would publish is scored against the truth
within the online protocol's tolerance (``after_verification``: correct, wrong poses, verified negatives).

Modules: :mod:`.mission_data` (MissionData: pings and poses, clouds cut like submaps), :mod:`.revisit`
(revisit pings), :mod:`.pairs` (build_test_set), :mod:`.methods`, :mod:`.runner` (evaluate_pairs,
run_paper_protocol), :mod:`.outcomes`, :mod:`.summary` (summarize_outcomes, PAPER: the paper's numbers),
:mod:`.bow_training` (train_bow and its training missions).
"""
