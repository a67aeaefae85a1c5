# T²VLA on the long suite from the few-shot flow-matching base (pi0 settings of the paper: constant
# lr 5e-6, clip 0.2, grad clip 1.0; exploration by the Flow-SDE noise level instead of a temperature).
# The base (30.8% at 15000 steps, below the 50-65% band; docs/RESULTS.md) comes from (H100, 2026-12-13 (130d189)):
# python -m t2vla_jax.calibrate --suites long --regimes flow_fewshot --max-steps 15000 --eval-every 3000 \
#     --lr 6e-4 --ema-decay 0.999 --out bases
inherit: paper_ttrl.yaml
stage: ttrl
run_dir: runs/long_flow
env: {suite: long}
policy: {kind: flow, size: small, denoise_steps: 5, noise_level: 0.5}
demos: {per_task: 5}
eval: {inits: 50, every: 10, videos: 4}
ttrl:
  base: bases/long_flow_fewshot
  epochs: 300
  groups: 16
  group_size: 8
  lr: 5.0e-6
  schedule: constant
  clip_low: 0.2
  clip_high: 0.2
  grad_clip: 1.0
