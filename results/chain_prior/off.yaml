pipeline:
  detection:
    verification:
      chain_prior: false
