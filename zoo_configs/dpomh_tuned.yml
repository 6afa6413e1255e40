# DPOMH-PPO on 12v6: the recipe of the shipped policy (usvhunt_sb3/pretrained/dpomh_12v6.zip).
#
#   python -m usvhunt_sb3.train --algo dpomh --env usv_hunt-12v6 --conf zoo_configs/dpomh_tuned.yml \
#       --seed 2 --eval-freq 245760 --eval-episodes 20    # about 42 + 21 minutes on one shared CPU core
#   # the shipped policy continues that run by 1 M PPO steps with the speed-keeping BC error:
#   python -m usvhunt_sb3.train --algo dpomh --env usv_hunt-12v6 --conf zoo_configs/dpomh_tuned.yml \
#       --seed 2 -f logs/hs1 --init-from logs/dpomh/usv_hunt-12v6_2/model.zip -n 1000000 \
#       --hyperparams bc_coef=1.0 bc_metric=heading_speed
#   python -m usvhunt_sb3.averaging logs/hs1/dpomh/usv_hunt-12v6_2 --last 3 --out logs/avg.zip   # seconds
#   # then 1 M more steps from that average with the 250 m teacher (the default heuristic from
#   # 2026-12-15 to 2026-12-18; the YAML's teacher_kwargs keep that day's join_weight, 150),
#   # tail-averaged, and the mean of the two averages (the shipped SOUP, section 28):
#   python -m usvhunt_sb3.train --algo dpomh --env usv_hunt-12v6 --conf zoo_configs/dpomh_tuned.yml \
#       --seed 2 -f logs/hss --init-from logs/avg.zip -n 1000000 \
#       --hyperparams bc_coef=1.0 bc_metric=heading_speed teacher_kwargs.separation=250
#   python -m usvhunt_sb3.averaging logs/hss/dpomh/usv_hunt-12v6_2 --last 3 --out logs/avg_hss.zip
#   python -m usvhunt_sb3.averaging logs/avg.zip logs/avg_hss.zip --out logs/soup.zip
#
# The shipped policy since the third change of 2026-12-15 (SOUP, section 28) is the last line: on the
# six 12v6 blocks that did not choose it 0.935 success, 215 s, 1.11 collisions per episode (the 250 m
# heuristic 0.95, 217 s, 0.06); 24v12 0.86, 48v24 0.82, 6 of 12 failing 0.49. This whole recipe with
# the 250 m teacher from the warm start on (seed 2, 1 M PPO steps) was worse (section 28).
# Before it, A_HS1 (docs/results.md section 25) was seed 2 of this recipe (M2, section 15),
# continued as above, then tail-averaged: the mean of the weights of the run's last three
# checkpoints (section 24; over 8 runs of dpomh and il, +0.036 +- 0.021 success and 6.3 +- 4.1 s
# sooner than the final model). On the six 12v6 blocks that did not choose it: 0.93 success, 220 s,
# 2.25 collisions per episode (the heuristic 0.92, 228 s, 1.91); 24v12 0.89, 48v24 0.88, 6 of 12
# failing 0.45. The continuation's bc_metric is not the YAML's default: a whole run with it from the
# warm start was not tried. Since 2026-12-14 (third
# change) the recipe observes the evader memory (env_kwargs.evader_memory, an extension of the paper's
# observation: each USV's last sightings of evaders out of its view, dead-reckoned). Without it the
# students lost evaders that left their view (68-78 % of the evaders left free by failed episodes);
# with it, the same recipe and seed: 0.49 -> 0.78 success after the warm start and 0.51 -> 0.74 after
# 2 M PPO steps on seeds 20000+; seed 2: 0.76 and 0.88 (seed 0: 0.73, 0.77; 3 seeds on 10000+: 0.87,
# 0.89, 0.90 after PPO); seed 2's final model 0.89 at 12v6 on 10000+,
# 0.78 at 24v12 and 0.88 at 48v24 (its tail average: 0.91, 0.75, 0.84). To train without the memory (the paper's observation, as every
# policy before): --env-kwargs evader_memory=false.
#
# TUNED, in the sense of "chosen from the runs recorded in docs/results.md", not by a sweep.
# What mattered, measured on 12v6 (docs/results.md has the numbers and commands):
# - PPO from scratch (zoo_configs/dpomh.yml, curriculum) reached 0 % success in 2.7 M steps;
# - a warm start by behaviour cloning of the heuristic plus DAgger rounds (`pretrain`) gave
#   ~20 % success before any PPO step;
# - plain PPO from that start (lr 1e-4 or 5e-5, clip 0.1, with or without r_cap x5) raised the
#   shaped reward but lost success (to 0-5 % within 0.5-0.75 M steps);
# - PPO with a behaviour-cloning term towards the heuristic on its own rollouts (`bc_coef`)
#   kept and raised success. No curriculum: the warm start already plays the full task.
# - dropout 0.1 on the FEB row embeddings (the paper's FEB has it; dpomh.yml does not): the same
#   recipe without it (the first shipped policy) scored 0.47 / 0.25 / 0.36 success on three blocks
#   of 100 fresh 12v6 seeds, with it 0.48 / 0.43 / 0.46 (docs/results.md, section 9);
# - the training seed (0.47 / 0.62 / 0.565 for seeds 0 / 1 / 2 over 200 episodes, section 11);
# - 1 M more PPO steps (`--init-from` the final model, `-n 1000000`): seed 1 0.53 -> 0.60 on the
#   selection seeds (that model, S1C, was the shipped policy until the memory), seed 2 0.54 -> 0.42
#   (section 12): no gain of the recipe, so n_timesteps stays 2e6.
# - the centralised critic: this recipe with --algo il (a local critic, all else equal; 4 seeds) scored
#   0.78 against dpomh's 0.83 over seeds 10000-40099 (paired over seeds: success +0.05 +- 0.06, not resolved;
#   completion -11.5 +- 4.3 s; reward per step level; section 17).
# - a five times larger time penalty (--env-kwargs r_time=0.1) for 1 M more PPO steps from the shipped
#   policy: -0.09 success and 9-16 s slower than the same continuation without it (section 18).
# - 1 M more PPO steps from the shipped policy with r_crash x3, a mix of 0-6 failures, each USV's own
#   reward (shared_reward: false) or half of it (team_spirit: 0.5): none beat the plain continuation
#   (sections 20, 22); the paper's shared reward stays.
# The network is otherwise the default DPOMH policy of dpomh.yml (GRU 128, pre-RNN [128, 128], FEB 32).
# The teacher: today's heuristic (group_radius 1.5; teacher_kwargs: {}). S1C, the policy shipped before,
# was trained with the heuristic of before 2026-12-14 (group_radius 2.5) and without the memory; to
# rerun it as it was, add `--hyperparams teacher_kwargs.group_radius=2.5 --env-kwargs evader_memory=false`.
# With today's heuristic (group_radius 1.5, 0.93 success at 12v6 against 0.82) as the teacher of
# 1 M more steps from S1C, success did not change; as the teacher of the whole
# recipe (seed 1, teacher_kwargs: {}), 0.49 after the warm start and 0.51 after 2 M PPO steps on
# seeds 20000+, against 0.53 with the old teacher and 0.60 for S1C (section 13).
# From S1C, neither a larger BC weight (bc_coef 3 for 1 M steps: 0.57) nor DAgger
# fine-tuning on its own play (pretrain.on_init, 4 rounds: 0.51; then 0.5 M PPO steps: 0.54) beat
# its 0.60 on seeds 20000+, nor did 4 M more PPO steps (0.68 against 0.68 on fresh seeds). The
# BC error bc_metric: heading_speed (1 M more steps, bc_coef 3) made the fleet faster, but on the
# blocks that did not pick it success stayed at 0.69 against 0.68, with more collisions (section 14).
# On M2 (with the memory) the same error with bc_coef 1 (HS1, 1 M steps) kept 0.90 success and
# finished 36-40 s sooner than the plain continuation, with twice the collisions (section 25).

default:
  n_timesteps: !!float 2e6   # PPO timesteps after the warm start (shipped: 2,002,944)
  policy: DPOMHPolicy
  n_envs: 4
  n_steps: 128
  batch_size: 1024
  n_epochs: 5
  learning_rate: !!float 1e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.1
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  bc_coef: 1.0
  teacher_kwargs:          # the teacher of M2 (the shipped policy's base run): HeuristicPolicy's defaults
    separation: 40.0       # of 2026-12-14; the default is 250 since 2026-12-15 (results section 27)
    join_weight: 150.0     # the default until 2026-12-18; 0 since (results section 45)
  policy_kwargs:
    rnn_type: gru
    centralised_critic: true
    lstm_hidden_size: 128
    pre_rnn_arch: [128, 128]
    activation_fn: torch.nn.ReLU
    features_extractor_class: usvhunt_sb3.extractors.FEBExtractor
    features_extractor_kwargs:
      embed_dim: 32
      dropout: 0.1
  env_kwargs:
    evader_memory: true    # the extension above; false: the paper's observation
  curriculum: null
  pretrain:
    teacher: heuristic
    steps: 4000          # world steps of teacher play (x 48 slots = 192,000 transitions)
    dagger_rounds: 3
    dagger_steps: 2000
    epochs: 20
    batch_episodes: 32
    learning_rate: !!float 1e-3
    vf_coef: 1.0
    log_std: -2.0
    dagger_log_std: -1.2
