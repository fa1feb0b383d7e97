# PPO residual on the admittance law, third version (issues 23 and 26 item 4): ppo_residual_v2.yml
# trained on the real perception and with a hold zone; nothing else changed.
# * perception_model: pipeline (was surrogate): the training envs measure the normal as the
#   held-out evaluations do (the ROI ray cast, the D405 error model, the estimator), so the
#   residual learns on the estimator's own errors (a wavy surface's plane-fit bias, a
#   tessellated part's facets), which the surrogate leaves out by design. 51 200 steps took
#   5-14 min of wall time on the shared 2-core machine.
# * residual hold_deg: 0.5 (new, ResidualConfig): the residual is off while the perceived error
#   is at or under 0.5 deg and fades in linearly up to fade_deg (2 deg), so the paper's law alone
#   holds the final alignment. With the linear fade alone the residual's gain near alignment is
#   several times the law's, and a residual that does not vanish there sets the final pose.
# * kept from v2: the reward below the band (reward.below_band 1.0) and the 0.085 m/s limit on
#   the executed twist (PolicyIO v_max_mps).
# rl-zoo3 format: python -m rl_zoo3.train --algo ppo --env InspectSurfaceLite-v1 \
#   --gym-packages inspect_env --conf-file training/hyperparams/ppo_residual_v3.yml
# Why each choice: training/hyperparams/README.md.
InspectSurfaceLite-v1:
  n_timesteps: 50000
  policy: MlpPolicy
  n_envs: 8
  env_kwargs:
    perception_model: pipeline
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
          hold_deg: 0.5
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
