pipeline:
  embedding:
    weights: results/training/domain_rand_scratch/best_e18.safetensors
