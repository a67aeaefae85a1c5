# Ablation (paper Table "advantage shaping", Appendix D): fusion weight strategy static instead of min-max.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_fusion_static
reward: {fusion: static}
