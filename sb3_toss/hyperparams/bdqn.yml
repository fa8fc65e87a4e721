# BranchingDQN on Toss-v0 for rl-baselines3-zoo (python -m sb3_toss.zoo train --algo bdqn
# --env sb3_toss/Toss-v0). The paper's learner and budget: branching heads, learning rate
# 0.001, batch 64, gamma 0.8, epsilon 0.95 -> 0.05 over the run, 1000 episodes of 30 tosses.
# The main reward only: the zoo has no prior-knowledge stage (sb3-toss train does).
sb3_toss/Toss-v0:
  n_timesteps: !!float 30000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 100
  gamma: 0.8
  train_freq: 1
  gradient_steps: 1
  target_update_interval: 500
  exploration_fraction: 1.0
  exploration_initial_eps: 0.95
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[256, 256], head='branching')"
