# PPO fine-tune of a pixels policy warm-started by imitation (issue 26 item 1): ppo_pixels.yml's
# env, wrapper and observation, the actor first fitted by DAgger to the admittance law on the
# ground truth (--dagger-rounds), then PPO with a smaller step and less exploration.
# inspect-env train --config ppo_pixels_dagger.yml --dagger-rounds 4 --seed 0
# Why each choice: training/hyperparams/README.md.
InspectSurface-v1:
  n_timesteps: 200000
  policy: MultiInputPolicy
  n_envs: 8
  env_kwargs:
    perception_model: pipeline    # the image env has no surrogate; the policy never sees it
    depth_obs_source: raycast     # the image's pixels ray-cast, no render (much faster)
    raycast_method: analytic      # closed-form rays on the height field (faster again)
    max_episode_steps: 450        # 15 s, the harness's episode
  env_wrapper:
    - inspect_env.training.policy_io.PolicyIO:
        mode: pixels
        depth_gain: 2.0          # the image relative to its centre, 1.2 mm a level
  normalize: "dict(norm_obs=False, norm_reward=True)"
  n_steps: 128
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.00003        # 1/10 of ppo_pixels.yml: a fine-tune of the imitation policy
  ent_coef: 0.0
  clip_range: 0.1
  policy_kwargs: "dict(log_std_init=-2.5, net_arch=[64, 64], share_features_extractor=False)"
