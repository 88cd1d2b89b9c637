# SAC-SVG(H) for rl-zoo3:  python -m sb3_invariant_mbrl.zoo train --algo sac_svg --env HalfCheetah-v4
#
# MuJoCo entries follow the invariance paper's Table 3 (replay 1M, initial temperature 0.1, Adam lr 1e-4
# actor/critic and 1e-3 model, tau 0.005, gamma 0.99, SAC batch 1024, model batch 512, 4 model updates
# per env step, 1000 initial random steps, encoder and decoder 2 x 512) and the SAC-SVG reference's
# per-environment target-entropy schedules {init, final, decay} and run lengths (n_timesteps).
# Actor and critic: 4 x 512 (reference). Value expansion starts after 10k steps (reference).
# SACSVG's own default decoder is the reference's single linear layer: dynamics_kwargs "decoder_hidden: []".
#
# Horizon: every entry is H-3 (horizon: 3, the paper's and the reference's default; H counts actions).
# The paper's H-4 / H-5: add `--hyperparams horizon:5` (rl-zoo3 keeps only the last --hyperparams flag,
# so put every override in that one) and a log folder of their own, e.g. `-f logs/h5`.
#
# The paper reports returns at 200k steps: benchmarks/paper_tables.py trains with `-n 200000` by default.
# The entropy schedules carry the reference run length (total_steps), so a 200k run follows the first
# 200k steps of the reference schedule rather than squeezing the whole schedule into `-n`.
#
# On a CPU: `-params preset:cpu` replaces the sizes below with SACSVG's CPU preset (the other keys stay;
# see docs/zoo.md).
# The causal world model (a parent mask per state variable, docs/causal_model.md): add
# `model_trainer: causal` to an entry, with options in its model_trainer_kwargs (e.g. `discovery: drop`).
#
# Model-error monitoring, in any entry (the small entries below have it):
#   callback:
#     - sb3_invariant_mbrl.callbacks.ModelTestErrorCallback:
#         eval_freq: 10000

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
  policy_kwargs: "dict(net_arch=[512, 512, 512, 512])"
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

Hopper-v4:
  <<: *mujoco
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
  policy_kwargs: "dict(net_arch=[64, 64])"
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

InvertedPendulum-v4:
  <<: *small

InvertedPendulum-v5:
  <<: *small
