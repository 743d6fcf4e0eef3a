pipeline:
  detection:
    verification:
      fine_final_cost_ratio: 1.1
