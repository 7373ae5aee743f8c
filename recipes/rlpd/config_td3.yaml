# The RLPD the Demo2Reward paper ran in simulation ("we use [IBRL's] implementation of IBRL and RLPD"): the
# IBRL repository's baseline (release/cfgs/metaworld/rlpd.yaml) — IBRL's TD3 agent without the BC policy
# (act_method "rl", use_bc 0), half of every batch from the demos (mix_rl_rate 0.5), n-step 3, one update
# every 2 env steps, constant exploration noise 0.1, 50 uniform-random warm-up episodes. Networks CPU-sized as
# in the IBRL recipe (256 wide; IBRL's state critic: 10 heads, min over a random pair).
#   python recipes/rlpd/rlpd.py --config-name config_td3 demos.path=outputs/demos/metaworld_box-close
agent: td3
env:
  task: metaworld/assembly
  max_steps: 100          # policy steps (action repeat 2 inside the env)
  pixels: false
  shadows: true
  seed: 0
reward:
  source: gt              # gt | vlm | premature | strict
  mode: episode_end       # episode_end (the paper's RL) | per_step (its Fig. 2 example: a reward every step)
  fp_rate: 1.0
  progress_key: grasp_success  # premature: the MetaWorld info flag of a "progress" failure (coffee-push: near_object)
  fn_rate: 0.31
  critic: null
  model: vlm-sd
  demo_index: 0
  s3d_weights: null
  s3d_dict: null
  instruction: null
  best_json: null
  render_on_demand: true
demos:
  path: ???
  num_demos: 3
  terminal_at_end: true
network:
  hidden: [256, 256]
  latent: 50
  num_heads: 10
  num_min_heads: 2
collector:
  total_frames: 20000
  frames_per_batch: 100   # one episode
  init_random_frames: 0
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
