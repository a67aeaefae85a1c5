# The group-consensus self-reward (reward.mode: consensus, a rollout's path-DTW agreement with its group; it never
# reads the env's success) from spatial's full discrete base, with the KL to the SFT policy in the update's loss at
# 0.3, lr 1e-4, the trainer's 64 x 8 engine, 16 epochs, greedy and sampled success on the 500 SELECTION episodes
# before and after. Measured (docs/RESULTS.md, "Agreement within the group on all ten tasks of spatial"): greedy
# 87.2% -> 94.6% on the selection states, one seed, H100; without the KL term the same run falls to 77.0%. Its
# evaluation-state form (env.states=evaluation, three seeds with reward.mode=random beside it) is
# experiments/arms/consensus_spatial_full_kl_eval_{a,b}.txt.
stage: ttrl
run_dir: runs/consensus_spatial_full
env: {suite: spatial, states: selection}
policy: {kind: discrete, size: small}
eval: {inits: 50, every: 16, videos: 2, sampled: true}
reward: {mode: consensus}
ttrl:
  base: bases/spatial_discrete_full
  epochs: 16
  lr: 1.0e-4
  kl_loss_coef: 0.3
  checkpoint_every: 16
