# SAC residual on the admittance law from a zero residual (issues 14, 26): no behaviour cloning.
# rl-zoo3 format: python -m rl_zoo3.train --algo sac \
#   --env InspectSurfaceLite-v1 --gym-packages inspect_env --conf-file training/hyperparams/sac_residual.yml
# (rl-zoo3 starts from random actor weights; inspect-env train zeroes the mean layer first.)
# Issue 26 (training/hyperparams/README.md): a critic burn-in (the first 5000 steps collected
# by the zero residual itself, learning_starts 0, actor held), two training-only penalties in
# PolicyIO on the residual's change and size, 40 k steps, and the executed twist limited to
# 0.085 m/s (v_max_mps, as ppo_residual_v2.yml: a servo gain up to 1.05 stays under v_max).
# Held out, 3 seeds: each 50/50, 0.51-0.70x the law's convergence, peak <= 0.093 m/s (docs/rl.md).
InspectSurfaceLite-v1:
  n_timesteps: 40000
  policy: MlpPolicy
  n_envs: 4
  env_kwargs:
    perception_model: surrogate
    max_episode_steps: 450
  env_wrapper:
    - inspect_env.training.policy_io.PolicyIO:
        mode: residual
        residual:
          scale: 0.3
          fade_deg: 2.0
        v_max_mps: 0.085
        smooth_penalty: 0.5
        action_penalty: 0.5
  callback:
    - inspect_env.training.callbacks.CriticBurnIn:
        burn_in: 5000
  learning_rate: 0.0003
  buffer_size: 300000
  batch_size: 256
  learning_starts: 0
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
  ent_coef: auto_0.01
  policy_kwargs: "dict(log_std_init=-2.0, net_arch=[64, 64])"
