# Ablation (paper Table "dual expert" / Appendix F): reward.mode = global_only.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_global_only
reward: {mode: global_only}
