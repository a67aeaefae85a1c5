# T²VLA on the goal suite from the discrete base trained on full demonstrations (GPU; paper shapes:
# 16 groups x 8 rollouts, temperature 1.6, lr 5e-6 cosine, clip [0.2, 0.28], grad clip 2.0, beta 0.02).
# The base (80.0% at 9000 steps, inside the 80-92% band; seeds 0 and 1 of the recipe gave 78.6% and 78.4%;
# docs/RESULTS.md) sees the wrist camera too, and comes from (H100, 2026-12-13 (130d189)):
# python -m t2vla_jax.calibrate --suites goal --regimes discrete_full --decode mean --max-steps 12000 --eval-every 3000 \
#     --wrist-camera --lr 6e-4 --ema-decay 0.999 --seed 2 --out bases
inherit: paper_ttrl.yaml
stage: ttrl
run_dir: runs/goal_discrete
env: {suite: goal, wrist_camera: true}
policy: {kind: discrete, size: small}
demos: {per_task: 50}
eval: {inits: 50, every: 10, videos: 4}
ttrl:
  base: bases/goal_discrete_full
  epochs: 300
  groups: 16
  group_size: 8
  temperature: 1.6
  lr: 5.0e-6
  schedule: cosine
  clip_low: 0.2
  clip_high: 0.28
  grad_clip: 2.0
