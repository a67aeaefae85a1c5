# T²VLA on the spatial suite from the discrete base trained on full demonstrations (GPU; paper shapes:
# 16 groups x 8 rollouts, temperature 1.6, lr 5e-6 cosine, clip [0.2, 0.28], grad clip 2.0, beta 0.02).
# The base comes from: python -m t2vla_jax.calibrate --suites spatial --out bases
inherit: paper_ttrl.yaml
stage: ttrl
run_dir: runs/spatial_discrete
env: {suite: spatial}
policy: {kind: discrete, size: small}
demos: {per_task: 50}
eval: {inits: 50, every: 10, videos: 4}
ttrl:
  base: bases/spatial_discrete_full
  epochs: 300
  groups: 16
  group_size: 8
  temperature: 1.6
  lr: 5.0e-6
  schedule: cosine
  clip_low: 0.2
  clip_high: 0.28
  grad_clip: 2.0
