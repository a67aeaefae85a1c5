# The env-success oracle (the ceiling arm) from goal's 1-shot discrete base: the trainer's default engine
# settings (config.TTRLConfig: 64 groups x 8 rollouts, lr 1e-4 constant, 8 minibatch steps an epoch, per-rollout
# loss mean over the acted tokens, no KL, no entropy bonus) with rollouts at T = 0.5, where this base samples as
# well as it decodes greedily on the selection states (T = 1.0 samples at less than half the greedy rate on
# object); 32 epochs; greedy and sampled success on the 500 evaluation episodes before and after
# (28.2% -> 48.5% greedy on the evaluation states, three seeds; docs/RESULTS.md, "The oracle at T = 0.5 on the
# 1-shot bases"). The random control is the same with reward.mode=random; the selection-state form sets
# env.states=selection.
stage: ttrl
run_dir: runs/oracle_goal_1shot
env: {suite: goal}
policy: {kind: discrete, size: small}
eval: {inits: 50, every: 16, videos: 2, sampled: true}
reward: {mode: env_success}
ttrl:
  base: bases/goal_discrete_1shot
  epochs: 32
  checkpoint_every: 16
  temperature: 0.5
