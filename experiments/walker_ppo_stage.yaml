# PPO walker policy trained on the stage actuator (issue 21): experiments/walker_ppo.yaml with
# `actuator: stage`, so the walker sees the stroke the Xeryon makes of the commanded one when
# `metarobo replay-policy` streams it (metarobo/hardware/stage.py: setpoints one 5 ms tick ahead,
# the emulator's acceleration-limited motion law for the 40 g moving mass), not a stroke that turns
# in zero time. Training starts from the shipped ideal-actuator policy's weights (init_policy) and
# fine-tunes them on the stage's stroke. `metarobo train-policy experiments/walker_ppo_stage.yaml
# --out out/walker_ppo_stage` (200k steps, 844 s with one thread on the shared VM; docs/walker.md has what it reached).
algorithm: ppo
seed: 0
init_policy: ../checkpoints/walker_ppo
total_timesteps: 200000
n_envs: 64
env:
  model: full
  actuator: stage            # ideal (default) | stage
  control_period_s: 0.02     # a whole number of 5 ms stream ticks
  episode_time_s: 5.0
  forward: -1.0              # walk to -x: the direction the env default design walks
  smoothness_penalty: 0.1    # mm/s per unit action change squared
hyperparameters:             # as experiments/walker_ppo.yaml but the learning rate
  ppo:
    n_steps: 64
    batch_size: 512
    n_epochs: 10
    learning_rate: 1.0e-4        # a third of walker_ppo.yaml's: fine-tuning, not learning from scratch
    learning_rate_final: 1.0e-5
    gamma: 0.9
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
  log_std_init: -2.0
checkpoint_every_steps: 50000
eval_every_steps: 25000
n_eval_episodes: 16
baseline_grid: 21
