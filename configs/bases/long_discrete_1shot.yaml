# bases/long_discrete_1shot: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/long_discrete_1shot.yaml --out DIR
# (the shipped base: H100, 2026-12-14, ca76b15; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [long]
regimes: [discrete_1shot]
size: base
decode: [argmax]
max_steps: 6000
eval_every: 1000
