# bases/spatial_discrete_1shot: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/spatial_discrete_1shot.yaml --out DIR
# (the shipped base: H100, 2026-12-12; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [spatial]
regimes: [discrete_1shot]
speed_min: 0.55
max_steps: 4000
eval_every: 500
decode: [argmax]
