# bases/object_discrete_full: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/object_discrete_full.yaml --out DIR
# (the shipped base: H100, 2026-12-13, 5592bba; docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
suites: [object]
regimes: [discrete_full]
image_size: 64
decode: [mean, argmax]
max_steps: 4000
eval_every: 1000
