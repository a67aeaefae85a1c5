# Ablation (paper Table "dual expert" / Appendix F): reward.mode = raw_confidence.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_raw_confidence
reward: {mode: raw_confidence}
