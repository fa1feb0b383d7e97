# PPO residual on the curvature feed-forward with its tracking gain, trained on the scan
# scenario (issue 26 item 3): the operator's 0.02 m/s raster over curved surfaces, 20 s
# episodes, from a zero residual (the first policy is exactly admittance-curvature-track).
# No fade: the residual acts on the tracking error below 1 deg too, where the below-band
# reward pays down to 0.2 deg. Results and why: docs/rl.md "Scanning, learned".
InspectSurfaceLite-v1:
  n_timesteps: 100000
  policy: MlpPolicy
  n_envs: 8
  env_kwargs:
    perception_model: surrogate
    max_episode_steps: 600
    surface_kinds: [cyl_convex, cyl_concave, sphere, freeform]
    initial_error_deg: [5.0, 20.0]
    operator: {kind: scan, speed_mps: 0.02}
    reward: {below_band: 1.0}
  env_wrapper:
    - inspect_env.training.policy_io.PolicyIO:
        mode: residual
        residual:
          scale: 0.3
          fade_deg: 0.0
          base: admittance-curvature-track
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
