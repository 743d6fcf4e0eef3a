pipeline:
  detection:
    matching:
      retarget_min_gain_m: 15.0
