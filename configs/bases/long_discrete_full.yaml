# bases/long_discrete_full: its recipe for python -m t2vla_jax.calibrate --recipe configs/bases/long_discrete_full.yaml --out DIR
# (the shipped base: H100, 2026-12-14, ca76b15 (cut by its time budget at 9000 steps; then 4 actions per chunk, CPU, 2026-12-14, 5d6222a); docs/RESULTS.md, "Each base's recipe and rule").
# Options not named take calibrate's defaults (python -m t2vla_jax.calibrate --help).
# Its greedy rule was then made its own with:
#   python -m t2vla_jax.bases set-rule --base bases/long_discrete_full --rule mean --execute 4 --measured docs/measurements/execute/long_discrete_full_inits50_cpu.json
suites: [long]
regimes: [discrete_full]
size: base
decode: [mean]
max_steps: 12000
eval_every: 3000
wrist_camera: true
lr: 0.0006
ema_decay: 0.999
object_aux: 0.3
seed: 1
