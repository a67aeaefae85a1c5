# The env-success oracle from spatial's few-shot flow base on its two weakest tasks that it solves at all, at CPU
# size: 8 groups x 8 rollouts, 2 minibatch steps an epoch, lr 3e-5, the KL to the SFT policy in the loss at 0.3,
# 10 epochs, exploration by the base's Flow-SDE noise (docs/RESULTS.md, "The flow policy: the oracle on a CPU
# pair"; about 17 minutes on a 2-core CPU). The random control is the same with reward.mode=random; the
# evaluation-state form sets env.states=evaluation.
stage: ttrl
run_dir: runs/oracle_spatial_flow_pair
env: {suite: spatial, tasks: [next_to_green_box, left_of_red_block], states: selection}
policy: {kind: flow, size: small}
eval: {inits: 50, every: 10, videos: 0, sampled: true}
reward: {mode: env_success}
ttrl:
  base: bases/spatial_flow_fewshot
  epochs: 10
  groups: 8
  minibatches: 2
  lr: 3.0e-5
  kl_loss_coef: 0.3
  checkpoint_every: 2
