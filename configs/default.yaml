# The default run of `python -m t2vla_jax.train`: the whole pipeline (demos -> SFT -> T²VLA with
# evaluation before and after) on two goal-suite tasks, sized to finish in a few minutes on a 2-core CPU.
# The paper-sized runs are configs/<suite>_<policy>.yaml (GPU).
stage: pipeline
seed: 0
run_dir: runs/default
env:
  suite: goal
  tasks: [press_button, open_drawer]
  image_size: 32
policy:
  kind: discrete
  size: tiny
demos:
  per_task: 10
sft:
  steps: 600
  batch_size: 32
  lr: 1.0e-3
  warmup: 50
  log_every: 100
eval:
  inits: 5
  every: 2
  videos: 2
  video_size: 64
ttrl:
  epochs: 4
  groups: 2
  group_size: 4
  minibatches: 2
  checkpoint_every: 2
