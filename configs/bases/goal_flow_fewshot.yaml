# bases/goal_flow_fewshot: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/goal_flow_fewshot.yaml --out DIR
# (the shipped base: H100, 2026-12-13, 20c456f; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [goal]
regimes: [flow_fewshot]
max_steps: 6000
eval_every: 500
