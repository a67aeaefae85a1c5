# bases/goal_discrete_full: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/goal_discrete_full.yaml --out DIR
# (the shipped base: H100, 2026-12-13, 130d189; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [goal]
regimes: [discrete_full]
decode: [mean]
max_steps: 12000
eval_every: 3000
wrist_camera: true
lr: 0.0006
ema_decay: 0.999
seed: 2
