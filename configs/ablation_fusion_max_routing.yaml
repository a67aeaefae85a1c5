# Ablation (paper Table "advantage shaping", Appendix D): fusion weight strategy max_routing instead of min-max.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_fusion_max_routing
reward: {fusion: max_routing}
