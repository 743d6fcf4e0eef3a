pipeline:
  detection:
    verification:
      fine_final_cost_ratio: 1.1
      distortion_min_mahalanobis2: 4.0
      distortion_polish: true
