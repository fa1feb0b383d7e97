# PPO from random weights on the depth image (issue 26 item 1): the policy sees the image and its
# previous action, nothing from the perception pipeline, and commands the tilt rate (the direct
# action of ppo.yml). SB3's MultiInputPolicy: NatureCNN on the image, the previous action beside.
# inspect-env train --config training/hyperparams/ppo_pixels.yml --seed 0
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
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=[64, 64])"
