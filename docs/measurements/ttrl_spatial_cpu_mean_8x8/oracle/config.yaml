stage: ttrl
seed: 0
run_dir: runs/cpu_oracle
resume: false
progress: false
env:
  suite: spatial
  tasks: null
  image_size: 32
  max_steps: null
policy:
  kind: discrete
  size: small
  horizon: 8
  n_bins: 256
  decode: mean
  decode_sigma: 2.0
  denoise_steps: 5
  noise_level: 0.5
demos:
  per_task: 50
  path: null
  hold_steps: 16
  keep_failed: false
  speed_min: 0.55
  speed_max: 1.0
sft:
  steps: 2000
  batch_size: 64
  lr: 0.0003
  weight_decay: 0.0001
  warmup: 100
  log_every: 100
  ema_decay: 0.0
  checkpoint: null
eval:
  inits: 10
  every: 10
  videos: 0
  video_size: 96
reward:
  mode: env_success
  fusion: minmax
  similarity: dtw
  normalization: per_task
  per_batch_advantage: false
  kl_reduce: sum
ttrl:
  epochs: 100
  groups: 8
  group_size: 8
  temperature: 1.6
  init_source: eval
  lr: 5.0e-06
  schedule: cosine
  weight_decay: 0.0
  clip_low: 0.2
  clip_high: 0.28
  entropy_coef: 0.005
  grad_clip: 2.0
  update_epochs: 1
  minibatches: 1
  loss_agg: token_mean
  kl_coef: 0.02
  kl_target: 0.04
  kl_horizon: 10000.0
  adaptive_kl: true
  pool_size: 5
  idle_chunks: 2
  idle_threshold: 0.004
  checkpoint_every: 10
  keep_checkpoints: 3
  base: bases/spatial_discrete_full
