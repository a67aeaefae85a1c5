# The paper's T²VLA settings (its hyper-parameter table, SimpleVLA-RL's sampling): 16 groups x 8 rollouts,
# temperature 1.6, lr 5e-6 cosine, one update per epoch, token-mean loss over every token, entropy 0.005,
# KL beta 0.02 adaptive to 0.04. The trainer's defaults differ (config.TTRLConfig): those are the settings
# under which the env-success oracle lifts the 1-shot bases here (docs/RESULTS.md). Inherit this file to
# run the paper's setup; configs/<suite>_<policy>.yaml do.
ttrl:
  groups: 16
  group_size: 8
  temperature: 1.6
  lr: 5.0e-6
  schedule: cosine
  entropy_coef: 0.005
  update_epochs: 1
  minibatches: 1
  loss_agg: token_mean
  token_mask: all
  gripper_sign: false
  kl_coef: 0.02
  kl_target: 0.04
  adaptive_kl: true
