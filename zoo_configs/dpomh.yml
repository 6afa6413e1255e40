# DPOMH-PPO hyperparameters, rl-zoo3 format: one section per env id, merged over `default`.
# Any usv_hunt-NvM without a section of its own uses `default` alone. Shared by the variants
# (`il`, and the encoder baselines), whose registry entries override `policy_kwargs`.
#
# UNTUNED STARTING VALUES, chosen for a 2-core CPU machine; they are not the paper's (its
# hyperparameter table is lost from our copy) and no sweep has been run yet. PPO from scratch
# with them does not capture at 12v6 within 2.7 M steps (docs/results.md); the recipe of the
# shipped policy (behaviour-cloning warm start + `bc_coef`) is zoo_configs/dpomh_tuned.yml.
# This file stays the from-scratch setting that `make compare` gives every method alike.
#
# Units: `n_envs` counts world copies; the VecEnv has n_envs * N slots (one per USV), so a
# rollout holds n_steps * n_envs * N transitions and `batch_size` must divide it (with
# n_envs 4, n_steps 128 and batch 1024 that holds for every even N). `n_timesteps` counts
# transitions over all slots (SB3's num_timesteps).
#
# Read with yaml.safe_load; policy_kwargs is a mapping (never eval'd); string values of
# keys ending in _class / _fn are dotted names, imported only from torch.nn, torch.optim,
# usvhunt_sb3, stable_baselines3 and sb3_contrib. Numbers like 2e6 are numbers (usvhunt_sb3 reads YAML 1.2 floats; `!!float` works too).

default:
  n_timesteps: !!float 2e6
  policy: DPOMHPolicy
  n_envs: 4
  n_steps: 128
  batch_size: 1024
  n_epochs: 5
  learning_rate: lin_3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    rnn_type: gru
    centralised_critic: true
    lstm_hidden_size: 128
    pre_rnn_arch: [128, 128]
    activation_fn: torch.nn.ReLU
    features_extractor_class: usvhunt_sb3.extractors.FEBExtractor
    features_extractor_kwargs:
      embed_dim: 32
  env_kwargs: {}
  # docs/environment.md section 10: difficulty d rises linearly from 0 to 1 over the first half.
  curriculum:
    schedule: linear
    start: 0.0
    ramp_fraction: 0.5

usv_hunt-6v3:
  n_timesteps: !!float 1e6

usv_hunt-12v6:
  n_timesteps: !!float 3e6

usv_hunt-24v12:
  n_timesteps: !!float 4e6
  n_envs: 2   # 48 slots, as 12v6 with 4 worlds
