# Parameters of every bathy_lc_ros node (and `bathy-lc process --config`).
# Generated from bathy_lc_ros/config (the one place for defaults): scripts/gen_params.py
/**:
  ros__parameters:
    topics:
      pings: /mbes/pings
      dr_odom: /dr/odom
      gt_odom: /gt/odom
      tf_static: /tf_static
      submaps: /submaps
      loop_closures: /loop_closures
      submap_features: /submaps/features
      path: /slam/path
      submap_poses: /slam/submap_poses
      diagnostics: /diagnostics
      closure_markers: /loop_closures/markers
      map_cloud: /slam/map_cloud
    frames:
      map: map
      odom: odom
      base: base_link
      sonar: mbes_link
      sonar_extrinsic:
      - 0.0
      - 0.0
      - 0.0
      - 0.0
      - 0.0
      - 0.0
    input:
      dr_max_gap_s: 10.0
      dr_max_speed_mps: 10.0
      dr_jump_tolerance_m: 1.0
      ping_size_factor: 4.0
      ping_size_window: 101
      thin_large_pings: true
    submaps:
      spacing_m: 50.0
      radius_m: 100.0
      window_m: 100.0
      num_points: 8192
      presample_points: 16384
      min_points: 4096
      seed: 0
      downsample: grid
      outlier_neighbors: 12
      outlier_min_dz_m: 3.0
      outlier_mad_factor: 4.0
    embedding:
      weights: ''
      device: cpu
      num_threads: 1
      worker: process
      num_workers: 1
    drift:
      horizontal_fraction: 0.01
      vertical_fraction: 0.001
      yaw_deg: 0.5
      roll_pitch_deg: 0.05
      reference_distance_m: 1000.0
      min_sigma_trans_m: 0.01
      min_sigma_rot_deg: 0.01
    detection:
      candidates:
        search_radius_base_m: 100.0
        search_sigmas: 3.0
        search_radius_max_m: 300.0
        exclude_last_k: 10
        exclude_travel_m: 250.0
        grid_cell_m: 100.0
      matching:
        mode: learned
        weight_quantile: 0.7
        descriptor_threshold: 0.3
        cross_check: true
        depth_gate_m: 2.0
        min_matches: 10
        keep_multiple: false
        max_closures_per_source: 3
        max_registrations: 3
        prefer_strong: true
        retarget_min_gain_m: 0.0
        retarget_max_travel_m: 400.0
        dr_fallback_registrations: 2
      registration:
        svd_max_matches: 20
        ransac_iterations: 1000
        ransac_inlier_threshold_m: 3.0
        ransac_min_inliers: 3
        ransac_min_sample_area_m2: 10.0
        max_rotation_from_prior_deg: 20.0
        backend: small_gicp
        max_correspondence_distance_m: 5.0
        max_iterations: 150
        stall_chunk_iterations: 10
        stall_translation_m: 0.01
        stall_rotation_deg: 0.01
        voxel_m: 1.0
        num_neighbors: 20
        num_threads: 1
        rotation_epsilon_deg: 0.1
        translation_epsilon_m: 0.001
        cov_floor_trans_m: 0.1
        cov_floor_rot_deg: 0.2
      consistency:
        measure: roman_singh
        cell_m: 2.0
        min_points_per_cell: 1
        require_improvement: true
      verification:
        dr_gate_level: 0.999
        dr_gate_distortion: true
        dr_scale_learning: false
        dr_scale_min_closures: 5
        dr_scale_min_sigma: 0.5
        dr_scale_max_sigma: 3.0
        ransac_hypotheses: 3
        try_dr_prior: true
        fit_tau_m: 1.0
        fit_max_dist_m: 3.0
        min_overlap_fraction: 0.1
        ambiguity: true
        ambiguity_cost_ratio: 1.5
        ambiguity_min_z: 5.0
        ambiguity_min_separation_m: 3.0
        landscape_cell_m: 2.0
        landscape_max_shift_m: 100.0
        landscape_alternatives: 4
        fine_correspondence_distance_m: 2.0
        fine_final_cost_ratio: 1.1
        correlation_hypotheses: 2
        correlation_min_contrast: 3.0
        correlation_min_fit_overlap: 0.2
        correlation_max_yaw_deg: 6.0
        correlation_yaw_step_deg: 2.0
        correlation_min_overlap: 0.15
        landscape_ambiguity_ratio: 1.2
        min_effective_slope: 0.035
        inflate_sigma_m: 100.0
        weak_sigma_scale: 2.5
        inflate_below_slope: 0.015
        weak_ramp_slope: 0.05
        max_horizontal_sigma_m: 2.5
        weak_closure_sigma_m: 1.5
        weak_landscape_ratio: 2.0
        max_yaw_sigma_deg: 1.5
        resolution_min_z: 0.0
        resolution_shifts_m:
        - 1.0
        - 2.0
        - 3.0
        - 4.0
        - 6.0
        distortion_length_m: 100.0
        distortion_factor: 0.5
        distortion_refine: true
        distortion_prior_factor: 2.0
        distortion_max_sigmas: 5.0
        distortion_min_mahalanobis2: 4.0
        distortion_polish: true
        distortion_sigma_scale: 3.0
        information_normals_k: 0
        cluster_m: 10.0
        covariance_scale: 1.0
      seed: 0
    backend:
      prior_sigma_trans_m: 0.001
      prior_sigma_rot_deg: 0.001
      robust_kernel: cauchy
      robust_param: 1.0
      relinearize_threshold: 0.0001
      factorization: QR
      relinearize_skip: 1
      iterations_per_closure: 20
      min_closure_sigma_trans_m: 0.01
      min_closure_sigma_rot_deg: 0.01
      dr_bias: true
      dr_bias_correlation_s: 0.0
      dr_bias_scale_sigma: 0.01
      dr_bias_course_sigma_deg: 1.0
      dr_residual_fraction: 0.1
      distortion_bias: course
      distortion_bias_systematic_deg: 0.15
      distortion_bias_systematic_scale: 0.0015
      dr_bias_drift_sigma_mps: 0.01
      dr_scale_learning: true
      dr_scale_min_closures: 5
      dr_scale_min_sigma: 0.1
      dr_scale_max_sigma: 1.0
      dr_scale_max_evidence: 3.0
      dr_scale_rebuild_ratio: 1.25
      pcm: true
      pcm_level: 0.999
      gate: true
      gate_level: 0.999
      gate_informed_ratio: 0.5
      self_check: true
      self_check_rel_tol: 0.3
      self_check_abs_tol_m: 0.05
      self_check_cell_m: 2.0
    viz:
      cloud_voxel_m: 2.0
      cloud_max_points: 200000
      cloud_period_s: 5.0
      line_width_m: 1.0
      labels: true
    prior_map:
      bags: []
      offset_m: 20.0
      poses: joint
      yaw_sigma_deg: 1.0
      depth_sigma_m: 1.0
      pose_sigma_m: 0.05
      pose_sigma_deg: 0.05
      max_sigma_m: 0.7
      anchor_closures: 2
