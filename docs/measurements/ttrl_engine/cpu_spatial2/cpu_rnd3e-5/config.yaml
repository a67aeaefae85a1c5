stage: ttrl
seed: 0
run_dir: runs/cpu_engine/cpu_rnd3e-5
resume: false
progress: false
env:
  suite: spatial
  tasks:
  - between_plate_and_red_block
  - in_front_of_plate
  image_size: 32
  wrist_camera: false
  max_steps: null
  states: selection
policy:
  kind: discrete
  size: small
  horizon: 8
  n_bins: 256
  decode: argmax
  decode_sigma: 2.0
  denoise_steps: 5
  noise_level: 0.5
  flow_expert: mlp
  keypoints: 0
  object_aux: 0.0
  object_frame: world
  execute: 8
demos:
  per_task: 10
  path: null
  hold_steps: 16
  keep_failed: false
  speed_min: 0.55
  speed_max: 1.0
sft:
  steps: 600
  batch_size: 32
  lr: 0.001
  weight_decay: 0.0001
  warmup: 50
  log_every: 100
  ema_decay: 0.0
  augment_px: 2
  checkpoint: null
eval:
  inits: 50
  every: 10
  videos: 0
  sampled: true
  video_size: 64
reward:
  mode: random
  fusion: minmax
  similarity: dtw
  normalization: per_task
  per_batch_advantage: false
  kl_reduce: sum
  random_p: 0.5
ttrl:
  epochs: 20
  groups: 8
  group_size: 8
  temperature: 1.0
  init_source: eval
  lr: 3.0e-05
  schedule: constant
  weight_decay: 0.0
  clip_low: 0.2
  clip_high: 0.28
  entropy_coef: 0
  grad_clip: 2.0
  update_epochs: 1
  minibatches: 2
  loss_agg: seq_mean_token_mean
  token_mask: acted
  gripper_sign: true
  kl_coef: 0
  kl_target: 0.04
  kl_horizon: 10000.0
  adaptive_kl: false
  pool_size: 5
  idle_chunks: 2
  idle_threshold: 0.004
  checkpoint_every: 5
  keep_checkpoints: 3
  base: bases/spatial_discrete_1shot
