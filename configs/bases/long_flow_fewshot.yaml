# bases/long_flow_fewshot: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/long_flow_fewshot.yaml --out DIR
# (the shipped base: H100, 2026-12-13, 130d189; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [long]
regimes: [flow_fewshot]
max_steps: 15000
eval_every: 3000
lr: 0.0006
ema_decay: 0.999
