"""Evaluation on simulated missions with ground truth: the paper's test protocol (Tan et al. 2023, Sec. IV),
the online protocol (the `process` pipeline judged with GT), baselines, metrics, figures and the report.

Public API (heavy modules are imported lazily by the command):

- :mod:`.metrics`: ConfusionMatrix, relative_pose_error(s), ate, precision_recall_curve, summarize,
  cosine_similarity
- :mod:`.ground_truth`: read_ground_truth, interpolate_poses, GroundTruth, true_relative_pose, overlap_fraction,
  footprint_iou, submap_overlap, revisit_mask_from_gt, GroundTruthError
- :mod:`.protocol_paper` (a module per stage): MissionData, build_test_set, run_paper_protocol, train_bow, PAPER
  (the paper's numbers)
- :mod:`.protocol_online`: run_online_protocol, evaluate_online, RecordingPipeline
- :mod:`.baselines`: harris3d, shot, bow, fpfh
- :mod:`.report`: write_report, results_markdown; :mod:`.figures`
"""
