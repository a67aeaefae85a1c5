# The oracle baseline (SimpleVLA-RL's binary success reward), same shapes as spatial_discrete.yaml.
inherit: spatial_discrete.yaml
run_dir: runs/spatial_discrete_oracle
reward: {mode: env_success}
