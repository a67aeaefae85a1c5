# Ablation (paper Table "advantage shaping", Appendix D): fusion weight strategy amf instead of min-max.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_fusion_amf
reward: {fusion: amf}
