# Ablation (paper "DTW vs Euclidean"): lock-step Euclidean similarity instead of DTW.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_euclidean
reward: {similarity: euclidean}
