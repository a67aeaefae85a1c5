# bases/goal_discrete_1shot: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/goal_discrete_1shot.yaml --out DIR
# (the shipped base: H100, 2026-12-13, 20c456f; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [goal]
regimes: [discrete_1shot]
max_steps: 6000
eval_every: 500
decode: [argmax]
