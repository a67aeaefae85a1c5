# The env-success oracle (the ceiling arm) from goal's full discrete base (wrist camera, expected-bin decoding):
# the trainer's default engine settings (config.TTRLConfig: 64 groups x 8 rollouts, lr 1e-4 constant, 8 minibatch
# steps an epoch, per-rollout loss mean over the acted tokens, no KL, no entropy bonus) with rollouts at T = 1.0,
# chosen over T = 0.5 on the selection states (+7.6 against +3.2 points); 16 epochs; greedy and sampled success on
# the 500 evaluation episodes before and after (80.2% -> 87.3% greedy on the evaluation states, three seeds, with
# the random control at 73.5%; docs/RESULTS.md, "The oracle on a full base"). The random control is the same with
# reward.mode=random; the selection-state form sets env.states=selection.
stage: ttrl
run_dir: runs/oracle_goal_full
env: {suite: goal, wrist_camera: true}
policy: {kind: discrete, size: small}
eval: {inits: 50, every: 16, videos: 2, sampled: true}
reward: {mode: env_success}
ttrl:
  base: bases/goal_discrete_full
  epochs: 16
  checkpoint_every: 16
  temperature: 1.0
