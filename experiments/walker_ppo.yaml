# PPO walker policy (issue 5): stable-baselines3 PPO on metarobo/Walker-v0 with the full floor model
# (envs/full_model.py: the env's default walker, the velocity-optimised design of
# experiments/walker_velocity_found.yaml, on the floor; all 64 envs in one batched native run), 5 s episodes. `metarobo train-policy
# experiments/walker_ppo.yaml --out out/walker_ppo` (docs/walker.md has the measured time on 2 CPU
# cores); `--algorithm sac` selects SAC with the `sac` hyperparameters. `env: {model: map}` trains
# on the gait-map reduced model instead (minutes less, no schedule can beat a constant one there).
algorithm: ppo
seed: 0
total_timesteps: 600000
n_envs: 64
env:
  model: full
  control_period_s: 0.02
  episode_time_s: 5.0
  forward: -1.0              # walk to -x: the direction the env's default design (walker_velocity_found.yaml) walks
  smoothness_penalty: 0.1    # mm/s per unit action change squared
hyperparameters:             # per algorithm, passed to the SB3 class
  ppo:
    n_steps: 64                # per env: 4096 steps per update
    batch_size: 512
    n_epochs: 10
    learning_rate: 3.0e-4
    learning_rate_final: 3.0e-5  # linear decay: late updates stop jittering the policy
    gamma: 0.9                 # velocity follows the actuation within a few control periods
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
