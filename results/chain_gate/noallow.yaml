pipeline:
  detection:
    verification:
      dr_gate_distortion: false
