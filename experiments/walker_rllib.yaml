# PPO on metarobo/Walker-v0 with RLlib (issue 22): `metarobo train-rllib experiments/walker_rllib.yaml
# --out out/walker_rllib [--cluster auto]`. The full floor model, 5 s episodes, as experiments/walker_ppo.yaml;
# RLlib's env runners step single envs (one batched simulation per sub-env), spread over the CPUs of
# the machine or of the Ray cluster: add env runners as the cluster grows (docs/cluster.md). On one
# machine `metarobo train-policy experiments/walker_ppo.yaml` (SB3, all envs in one batched run) is faster.
seed: 0
iterations: 300              # 4096 env steps each: 1.2M env steps, as walker_ppo.yaml
checkpoint_every: 10
env:
  model: full
  control_period_s: 0.02
  episode_time_s: 5.0
  forward: 1.0
  smoothness_penalty: 0.1
env_runners:
  num_env_runners: 2         # processes (one CPU each); a cluster takes more
  num_envs_per_env_runner: 8
  rollout_fragment_length: 256
ppo:                         # RLlib PPOConfig.training keyword arguments (walker_ppo.yaml's PPO settings)
  train_batch_size_per_learner: 4096
  minibatch_size: 512
  num_epochs: 10
  lr: 3.0e-4
  gamma: 0.9
  lambda_: 0.95
  entropy_coeff: 0.0
model:                       # RLlib DefaultModelConfig
  fcnet_hiddens: [64, 64]
