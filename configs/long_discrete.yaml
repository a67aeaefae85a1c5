# T²VLA on the long suite from the discrete base trained on full demonstrations (GPU; paper shapes:
# 16 groups x 8 rollouts, temperature 1.6, lr 5e-6 cosine, clip [0.2, 0.28], grad clip 2.0, beta 0.02).
# The base (6000 SFT steps, below the 80-92% band; docs/RESULTS.md) is the larger backbone (size base),
# sees the wrist camera too, was trained with the auxiliary object-position loss (weight 0.3), and comes
# from (H100, 2026-12-14 (ca76b15); that run was cut by its time budget after the 9000-step evaluation):
# python -m t2vla_jax.calibrate --suites long --regimes discrete_full --size base --decode mean --max-steps 12000 \
#     --eval-every 3000 --wrist-camera --lr 6e-4 --ema-decay 0.999 --object-aux 0.3 --seed 1 --out bases
# Since 2026-12-14 (5d6222a) it executes 4 of each chunk's 8 actions before re-planning (its policy.json records
# execute: 4, which policy.execute: null below takes, in evaluation and in the rollouts; log-probs, KL and
# the update cover the executed actions): 71.6% [67.5, 75.4] on the CPU's 500 episodes, against 66.2% for
# whole chunks there (63.8% on the H100). Set policy.execute: 8 to run whole chunks.
inherit: paper_ttrl.yaml
stage: ttrl
run_dir: runs/long_discrete
env: {suite: long, wrist_camera: true}
policy: {kind: discrete, size: base, object_aux: 0.3}
demos: {per_task: 50}
eval: {inits: 50, every: 10, videos: 4}
ttrl:
  base: bases/long_discrete_full
  epochs: 300
  groups: 16
  group_size: 8
  temperature: 1.6
  lr: 5.0e-6
  schedule: cosine
  clip_low: 0.2
  clip_high: 0.28
  grad_clip: 2.0
