# Eq. 12's KL penalty averaged over the effective horizon instead of summed (reward.kl_reduce), so that it
# neither grows with a rollout's length nor swamps the similarity reward's small spread (docs/RESULTS.md).
inherit: spatial_discrete.yaml
run_dir: runs/ablation_kl_mean
reward: {kl_reduce: mean}
