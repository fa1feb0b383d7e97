# PPO from random weights, no base controller (issue 14): the policy commands the camera twist.
# rl-zoo3 format: python -m rl_zoo3.train --algo ppo --env InspectSurfaceLite-v1 \
#   --gym-packages inspect_env --conf-file training/hyperparams/ppo.yml
# inspect-env train --config training/hyperparams/ppo.yml --seed 0 1 2
# Why each choice: training/hyperparams/README.md.
InspectSurfaceLite-v1:
  n_timesteps: 100000
  policy: MlpPolicy
  n_envs: 8
  env_kwargs:
    perception_model: surrogate   # fast stand-in of the pipeline for training
    max_episode_steps: 450        # 15 s, the harness's episode
  env_wrapper:
    - inspect_env.training.policy_io.PolicyIO:
        mode: direct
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
