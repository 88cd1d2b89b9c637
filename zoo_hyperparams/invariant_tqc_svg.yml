# Invariant-TQC-SVG(H) for rl-zoo3:  python -m sb3_invariant_mbrl.zoo train --algo invariant_tqc_svg --env HalfCheetah-v4
#
# The settings of invariant_sac_svg.yml (read its notes: horizons, run lengths, entropy schedules, callbacks) on
# sb3-contrib's TQC critic. Where the SAC-SVG settings do not apply, rl-zoo3's tqc.yml settings are used:
# 2 critics of 25 quantiles (policy_kwargs n_quantiles, n_critics), 2 top quantiles dropped per critic
# (top_quantiles_to_drop_per_net; 5 on Hopper, as rl-zoo3 has it). rl-zoo3's TQC starts learning after 10k
# random steps; these entries keep SAC-SVG's 1000 (the world model wants data early, as in invariant_sac_svg.yml).
#
# On a CPU: `-params preset:cpu` replaces the sizes below with TQCSVG's CPU preset (SACSVG's CPU sizes with
# the same 2 x 25 quantile critics; the other keys stay; see docs/zoo.md).

HalfCheetah-v4: &mujoco
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-4
  buffer_size: 1000000
  learning_starts: 1000
  batch_size: 1024
  tau: 0.005
  gamma: 0.99
  ent_coef: 'auto_0.1'
  top_quantiles_to_drop_per_net: 2
  policy_kwargs: "dict(net_arch=[512, 512, 512, 512], n_quantiles=25, n_critics=2)"
  horizon: 3
  model_learning_rate: !!float 1e-3
  model_batch_size: 512
  model_gradient_steps: 4
  value_expansion_starts: 10000
  dynamics_kwargs:
    encoder_hidden: [512, 512]
    latent_dim: 512
    gru_hidden: 512
    gru_layers: 2
    decoder_hidden: [512, 512]
  reward_net_arch: [512, 512]
  termination_net_arch: [512, 512]
  target_entropy: {init: -2.0, final: -3.0, decay: 1.0, total_steps: 2000000}
  model_trainer: 'invariant'
  model_trainer_kwargs:
    invariance_weight: 1.0
    critic_hidden: [512]

Hopper-v4:
  <<: *mujoco
  top_quantiles_to_drop_per_net: 5
  n_timesteps: !!float 1e6
  target_entropy: {init: 0.0, final: -2.0, decay: 0.03125, total_steps: 1000000}

Walker2d-v4:
  <<: *mujoco
  target_entropy: {init: -2.0, final: -8.0, decay: 0.0625, total_steps: 2000000}

# Ant-v4's observations leave out contact forces (27-d), as in the reference.
Ant-v4:
  <<: *mujoco
  target_entropy: {init: 0.0, final: -2.0, decay: 4.0, total_steps: 2000000}

# Humanoid-v4 observes 376 dimensions (cinert, cvel, ... included); MBPO and the reference used 45 (qpos[2:], qvel):
# that is HumanoidTruncatedObs-v4 / -v5 (registered by this package, sb3_invariant_mbrl/envs/mbpo_humanoid.py),
# and Humanoid-v5 below (the same 45 through env_kwargs). Constant target entropy -2.
Humanoid-v4: &humanoid
  <<: *mujoco
  n_timesteps: !!float 5e6
  target_entropy: -2.0

# MBPO's truncated observation, for runs comparable with MBPO-style results.
HumanoidTruncatedObs-v4:
  <<: *humanoid

HumanoidTruncatedObs-v5:
  <<: *humanoid

# v5: bug fixes, returns not comparable with v4. Same settings; Ant and Humanoid get the reference's observations.
HalfCheetah-v5:
  <<: *mujoco

Hopper-v5:
  <<: *mujoco
  top_quantiles_to_drop_per_net: 5
  n_timesteps: !!float 1e6
  target_entropy: {init: 0.0, final: -2.0, decay: 0.03125, total_steps: 1000000}

Walker2d-v5:
  <<: *mujoco
  target_entropy: {init: -2.0, final: -8.0, decay: 0.0625, total_steps: 2000000}

Ant-v5:
  <<: *mujoco
  target_entropy: {init: 0.0, final: -2.0, decay: 4.0, total_steps: 2000000}
  env_kwargs:
    include_cfrc_ext_in_observation: False

Humanoid-v5:
  <<: *mujoco
  n_timesteps: !!float 5e6
  target_entropy: -2.0
  env_kwargs:
    include_cinert_in_observation: False
    include_cvel_in_observation: False
    include_qfrc_actuator_in_observation: False
    include_cfrc_ext_in_observation: False

# Small entries that learn in minutes on a CPU (small networks, one model update per step).
Pendulum-v1: &small
  n_timesteps: 10000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 100000
  learning_starts: 500
  batch_size: 256
  ent_coef: 'auto_0.1'
  top_quantiles_to_drop_per_net: 2
  policy_kwargs: "dict(net_arch=[64, 64], n_quantiles=25, n_critics=2)"
  horizon: 3
  model_learning_rate: !!float 1e-3
  model_batch_size: 64
  model_gradient_steps: 1
  value_expansion_starts: 1000
  dynamics_kwargs:
    encoder_hidden: [64]
    latent_dim: 64
    gru_hidden: 64
    gru_layers: 1
  reward_net_arch: [64, 64]
  termination_net_arch: [64, 64]
  # logs model_error/<model>/h<k>: the k-step test error of the world model on data it has not seen
  callback:
    - sb3_invariant_mbrl.callbacks.ModelTestErrorCallback:
        eval_freq: 1000
  model_trainer: 'invariant'
  model_trainer_kwargs:
    invariance_weight: 1.0
    critic_hidden: [64]
    critic_output_dim: 32

InvertedPendulum-v4:
  <<: *small

InvertedPendulum-v5:
  <<: *small
