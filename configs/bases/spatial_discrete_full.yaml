# bases/spatial_discrete_full: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/spatial_discrete_full.yaml --out DIR
# (the shipped base: H200, 2026-12-12 (then its greedy rule re-measured on the CPU, 2026-12-13); docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
# Its greedy rule was then made its own with:
#   python -m t2vla_jax.bases set-rule --base bases/spatial_discrete_full --rule mean --measured docs/measurements/decode_rules/spatial_discrete_full_inits50_cpu.json
suites: [spatial]
regimes: [discrete_full]
speed_min: 0.9
max_steps: 6000
eval_every: 500
decode: [argmax]
