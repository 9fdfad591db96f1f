# PPO walker policy (issue 5): stable-baselines3 PPO on metarobo/Walker-v0 (gait-map reduced model of
# the path-optimised walker on the floor, envs/walker.py), 16 batched envs, 20 ms control period,
# 5 s episodes. `metarobo train-policy experiments/walker_ppo.yaml --out out/walker_ppo` (about 5
# minutes on 2 idle CPU cores; 1.2M steps reach 99.8 % of the best constant schedule, 400k 98.4 %);
# `--algorithm sac` selects SAC with the `sac` hyperparameters.
algorithm: ppo
seed: 0
total_timesteps: 1200000
n_envs: 16
env:
  control_period_s: 0.02
  episode_time_s: 5.0
  forward: 1.0               # walk to the right (+x): the direction the path-optimised design walks on the floor
  smoothness_penalty: 0.1    # mm/s per unit action change squared
hyperparameters:             # per algorithm, passed to the SB3 class
  ppo:
    n_steps: 256               # per env: 4096 steps per update
    batch_size: 512
    n_epochs: 10
    learning_rate: 3.0e-4
    gamma: 0.9                 # velocity follows the actuation within ~2 control periods (tau 45 ms)
    gae_lambda: 0.95
    ent_coef: 0.0
  sac:
    learning_rate: 3.0e-4
    batch_size: 256
    buffer_size: 100000
    learning_starts: 2000
    gamma: 0.9
policy_kwargs:
  net_arch: [64, 64]
  log_std_init: -2.0         # exploration std 0.14 in action units
checkpoint_every_steps: 50000
eval_every_steps: 25000
n_eval_episodes: 16
baseline_grid: 21
