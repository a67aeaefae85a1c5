# Ablation (paper Table "advantage shaping", Appendix D): fusion weight strategy sigmoid instead of min-max.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_fusion_sigmoid
reward: {fusion: sigmoid}
