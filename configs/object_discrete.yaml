# T²VLA on the object suite from the discrete base trained on full demonstrations (GPU; paper shapes:
# 16 groups x 8 rollouts, temperature 1.6, lr 5e-6 cosine, clip [0.2, 0.28], grad clip 2.0, beta 0.02).
# The base (80.4%, 64-pixel images, decoded by the mean) comes from:
#   python -m t2vla_jax.calibrate --suites object --regimes discrete_full --image-size 64 \
#       --decode mean argmax --max-steps 4000 --eval-every 1000 --out bases
inherit: paper_ttrl.yaml
stage: ttrl
run_dir: runs/object_discrete
env: {suite: object, image_size: 64}
policy: {kind: discrete, size: small}
demos: {per_task: 50}
eval: {inits: 50, every: 10, videos: 4}
ttrl:
  base: bases/object_discrete_full
  epochs: 300
  groups: 16
  group_size: 8
  temperature: 1.6
  lr: 5.0e-6
  schedule: cosine
  clip_low: 0.2
  clip_high: 0.28
  grad_clip: 2.0
