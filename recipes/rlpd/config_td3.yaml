# The RLPD the Demo2Reward paper ran in simulation ("we use [IBRL's] implementation of IBRL and RLPD"): the
# IBRL repository's baseline (release/cfgs/metaworld/rlpd.yaml) — IBRL's TD3 agent without the BC policy
# (act_method "rl", use_bc 0), half of every batch from the demos (mix_rl_rate 0.5), n-step 3, one update
# every 2 env steps, constant exploration noise 0.1, 50 uniform-random warm-up episodes, and its MetaWorld
# critic: 2 heads, min of both in the target, the actor loss and acting; orthogonal weights, zero biases; a
# straight-through clamp of the actor loss's noisy action. Networks CPU-sized (256 wide; the repo: 1024).
# Runs before 2026-12-16 used IBRL's 10-head state critic and torch's init: network.num_heads=10
# network.num_min_heads=2 network.init=uniform optim.actor_clamp=hard.
# config_td3_bc.yaml adds the imitation term that makes it learn in the paper's episode-end setting.
#   python recipes/rlpd/rlpd.py --config-name config_td3 demos.path=outputs/demos/metaworld_box-close
agent: td3
env:
  task: metaworld/assembly
  max_steps: 100          # policy steps (action repeat 2 inside the env)
  pixels: false
  shadows: true
  time_feature: false     # append t / max_steps to the state (the value of an end-only reward depends on t)
  seed: 0
reward:
  source: gt              # gt | vlm | premature | strict
  mode: episode_end       # episode_end (the paper's RL) | per_step (its Fig. 2 example: a reward every step)
  fp_rate: 1.0
  progress_key: grasp_success  # premature: the MetaWorld info flag of a "progress" failure (coffee-push: near_object)
  progress_below: null     # premature: read progress_key as a distance, progress = value < this (drawer-open: obj_to_target 0.1)
  fn_rate: 0.31
  critic: null
  model: vlm-sd
  demo_index: 0
  s3d_weights: null
  s3d_dict: null
  instruction: null
  best_json: null
  render_on_demand: true
  answer_rule: official   # vlm: a malformed answer is no success (official) | renormalize (P("1") over the two digits)
  label_in: worker        # vlm: who asks the critic at an episode's end: worker (each env; scales with workers) |
                          # trainer (one call per batch: workers never wait and load no model; with multi_async the
                          # trainer's calls run one at a time). Same rewards (docs/performance.md, "RL collection")
demos:
  path: ???
  num_demos: 3
  terminal_at_end: true
network:
  hidden: [256, 256]
  latent: 50
  num_heads: 2            # IBRL repo, MetaWorld critic (rl/critic.py): 2 heads, min of both
  num_min_heads: null     # null: min over all heads
  init: orthogonal        # orthogonal (IBRL's orth_weight_init, zero biases) | uniform (torch's default)
collector:
  total_frames: 20000
  frames_per_batch: 100   # one episode
  init_random_frames: 0
  kind: sync              # sync (this process) | multi_sync | multi_async | ray (torchrl's collectors). With a VLM
                          # server and free cores: multi_async, num_workers = free cores (1.8x frames/s at 4 on 2
                          # idle cores, 0.6x on busy ones); sync keeps seeded runs exact (docs/performance.md)
  num_workers: 1          # env workers (1 for sync)
  ray_address: null       # ray: a running cluster ("auto" or host:port); null starts a local instance
  warmup_episodes: 50     # IBRL repo: num_warm_up_episode 50, random actions without a BC policy
optim:
  lr: 1.0e-4
  batch_size: 256
  updates_per_batch: 50   # IBRL repo: update_freq 2
  gamma: 0.99
  n_steps: 3              # IBRL repo: nstep 3
  tau: 0.01
  policy_noise: 0.1
  noise_clip: 0.3
  exploration_noise: 0.1  # IBRL repo: stddev_max = stddev_min = 0.1
  offline_fraction: 0.5   # mix_rl_rate 0.5
  actor_clamp: straight_through  # IBRL's TruncatedNormal clamp | hard (no gradient past ±1)
  bc_coef: 0.0            # > 0: RLPD+BC, lambda * ||pi(s) - a_demo||^2 on the batch's demo rows
replay_buffer:
  size: 50000            # transitions; IBRL repo: replay_buffer_size 500 (episodes: its replay stores whole
                         # episodes) of 100 steps. Runs before 2026-12-16 used 100000.
eval:
  every_frames: 2000
  episodes: 5
logger:
  backend: csv
  exp_name: rlpd_td3
  log_dir: outputs/rl
device: cpu             # cpu | cuda | cuda:N | auto (CUDA where there is one): networks and sampled
                        # batches; the simulators, reward transforms and replay storage stay on the CPU
threads: 1
