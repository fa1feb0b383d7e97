# PPO residual on the admittance law, second version (issue 26 item 4): ppo_residual.yml with
# the two residual gaps of issue 14 closed.
# * reward.below_band: 1.0 (an env option, off by default): pays below the 1 deg band, 0 at
#   1 deg rising to +1 a step at 0.2 deg, so the final error is pushed well inside the band.
# * PolicyIO v_max_mps: 0.085 (was 0.095): the executed twist is limited to 0.085 m/s, so a
#   servo gain of 1.05 (the randomised range's top) gives at most 0.089 m/s, under v_max 0.1,
#   and even a gain of 1.2 (eval --stress's top) 0.102 m/s, inside the harness's 5 %.
# rl-zoo3 format: python -m rl_zoo3.train --algo ppo --env InspectSurfaceLite-v1 \
#   --gym-packages inspect_env --conf-file training/hyperparams/ppo_residual_v2.yml
# Why each choice: training/hyperparams/README.md.
InspectSurfaceLite-v1:
  n_timesteps: 50000
  policy: MlpPolicy
  n_envs: 8
  env_kwargs:
    perception_model: surrogate
    max_episode_steps: 450
    reward:
      below_band: 1.0
  env_wrapper:
    - inspect_env.training.policy_io.PolicyIO:
        mode: residual
        v_max_mps: 0.085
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
