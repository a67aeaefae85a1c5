# The env-success oracle (the ceiling arm) from goal's 1-shot discrete base with the trainer's default
# engine settings (config.TTRLConfig: 64 groups x 8 rollouts, T = 1.0, lr 1e-4 constant, 8 minibatch steps
# an epoch, per-rollout loss mean over the acted tokens, no KL, no entropy bonus), 16 epochs, greedy and
# sampled success on the 500 evaluation episodes before, midway and after (docs/RESULTS.md). The random
# control is the same with reward.mode=random; the selection-state form sets env.states=selection.
stage: ttrl
run_dir: runs/oracle_goal_1shot
env: {suite: goal}
policy: {kind: discrete, size: small}
eval: {inits: 50, every: 8, videos: 2, sampled: true}
reward: {mode: env_success}
ttrl:
  base: bases/goal_discrete_1shot
  epochs: 16
  checkpoint_every: 8
