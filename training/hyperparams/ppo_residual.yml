# PPO residual on the admittance law from a zero residual (issue 14): no behaviour cloning.
# rl-zoo3 format: python -m rl_zoo3.train --algo ppo --env InspectSurfaceLite-v1 \
#   --gym-packages inspect_env --conf-file training/hyperparams/ppo_residual.yml
# (rl-zoo3 starts the residual from its random initial weights; inspect-env train zeroes the
# mean layer first.) Why each choice: training/hyperparams/README.md.
InspectSurfaceLite-v1:
  n_timesteps: 50000
  policy: MlpPolicy
  n_envs: 8
  env_kwargs:
    perception_model: surrogate
    max_episode_steps: 450
  env_wrapper:
    - inspect_env.training.policy_io.PolicyIO:
        mode: residual
        residual:
          scale: 0.3
          fade_deg: 2.0
  normalize: "dict(norm_obs=False, norm_reward=True)"
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=[64, 64])"
