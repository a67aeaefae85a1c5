# Loss aggregation as Eq. 14 is written (sum over a rollout's tokens, mean over rollouts) instead of the
# token mean of DAPO/veRL, which weights long rollouts more.
inherit: spatial_discrete.yaml
run_dir: runs/ablation_seq_sum_mean
ttrl: {loss_agg: seq_sum_mean}
