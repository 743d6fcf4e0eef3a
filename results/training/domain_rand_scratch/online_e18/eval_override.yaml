pipeline:
  embedding:
    weights: /tmp/p/wts/scratch_e18.safetensors
