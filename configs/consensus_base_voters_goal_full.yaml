# The group-consensus self-reward voted by the frozen base (reward.mode: consensus, reward.consensus_reference: base:
# a rollout's path-DTW agreement with rollouts of the SFT policy from the same initial state; it never reads the
# env's success) from goal's full discrete base (wrist camera), the trainer's default engine settings
# (config.TTRLConfig: 64 groups x 8 rollouts, T = 1.0, lr 1e-4 constant, 8 minibatch steps an epoch, no KL, no
# entropy bonus), 16 epochs, greedy and sampled success on the 500 EVALUATION episodes before and after. Measured
# (docs/RESULTS.md, "Base voters on goal's full base: three seeds at 16 epochs"): greedy 80.1% -> 80.0% (-0.1
# [-2.6, +2.1]), +6.5 points [+4.0, +8.9] over the random control (reward.mode=random), three seeds, H100. The arms
# file of those runs is experiments/arms/consensus_base_voters_goal_eval16.txt; the selection-state form sets
# env.states=selection.
stage: ttrl
run_dir: runs/consensus_base_voters_goal_full
env: {suite: goal, wrist_camera: true, states: evaluation}
policy: {kind: discrete, size: small}
eval: {inits: 50, every: 16, videos: 2, sampled: true}
reward: {mode: consensus, consensus_reference: base}
ttrl:
  base: bases/goal_discrete_full
  epochs: 16
  checkpoint_every: 16
  temperature: 1.0
  record_rollouts: true
