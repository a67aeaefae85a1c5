# Ablation (paper Table "dual expert" / Appendix F): reward.mode = local_only.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_local_only
reward: {mode: local_only}
