# IBRL on a MetaWorld task with a chosen reward source. Defaults are CPU-sized (256-wide nets; IBRL's state
# critic: 10 heads, min over a random pair); IBRL's reference sizes for GPU users: network.hidden=[1024,1024],
# and network.num_heads=2 network.num_min_heads=null for its pixel critic (min(Q1, Q2)).
env:
  task: metaworld/assembly
  max_steps: 100          # policy steps (action repeat 2 inside the env)
  pixels: false           # state-based by default
  shadows: true           # critic-camera shadows (off: ~3.5x faster rendering, a different image)
  time_feature: false     # append t / max_steps to the state (the value of an end-only reward depends on t)
  seed: 0
reward:
  source: gt              # gt | vlm | premature | strict
  mode: episode_end       # episode_end (the paper's RL) | per_step (its Fig. 2 example: a reward every step)
  fp_rate: 1.0            # premature: P(fire) on a failed episode that grasped
  progress_key: grasp_success  # premature: the MetaWorld info flag of a "progress" failure (coffee-push: near_object)
  progress_below: null     # premature: read progress_key as a distance, progress = value < this (drawer-open: obj_to_target 0.1)
  fn_rate: 0.31           # strict: P(miss) on a success
  critic: null            # vlm: model id / folder / server URL
  model: vlm-sd           # vlm: vlm-sd | vlm-sd-full-video | vlm-sd-final-frame | vlm-sd-descr | icl | gvl | roboreward[-raw|-binary] | roboclip
  demo_index: 0           # vlm (icl, gvl, roboclip): the in-context / target demo
  s3d_weights: null       # roboclip: s3d_howto100m.pth
  s3d_dict: null          # roboclip: s3d_dict.npy
  instruction: null       # vlm: the instruction (default: the paper's generic one)
  best_json: null         # vlm: an optimize run's best.json
  render_on_demand: true  # vlm: render the critic camera only at the 5 frames the episode-end critic reads
  answer_rule: official   # vlm: a malformed answer is no success (official) | renormalize (P("1") over the two digits)
  label_in: worker        # vlm: who asks the critic at an episode's end: worker (each env; scales with workers) |
                          # trainer (one call per batch: workers never wait and load no model; with multi_async the
                          # trainer's calls run one at a time). Same rewards (docs/performance.md, "RL collection")
demos:
  path: ???               # a LeRobot dataset from `d2r collect`
  num_demos: 3
  terminal_at_end: true
network:
  hidden: [256, 256]
  latent: 50              # pixels: the encoder's output features (DrQ trunk)
  num_heads: 10            # IBRL's state critic (MultiFcQ); 2 heads did not learn in 13k frames (docs/objectives.md)
  num_min_heads: 2        # target: min over a random pair of heads; null: min over all heads
bc:
  warmup_episodes: 50     # IBRL: episodes rolled out with the BC policy into the buffer before RL starts
  steps: 2000
  lr: 1.0e-4
  batch_size: 256
collector:
  total_frames: 20000
  frames_per_batch: 100   # one episode
  init_random_frames: 0
  kind: sync              # sync (this process) | multi_sync | multi_async | ray (torchrl's collectors). With a VLM
                          # server and free cores: multi_async, num_workers = free cores (1.8x frames/s at 4 on 2
                          # idle cores, 0.6x on busy ones); sync keeps seeded runs exact (docs/performance.md)
  num_workers: 1          # env workers (1 for sync)
  ray_address: null       # ray: a running cluster ("auto" or host:port); null starts a local instance
optim:
  lr: 1.0e-4
  batch_size: 256
  updates_per_batch: 50   # IBRL: one update every 2 env steps
  gamma: 0.99
  n_steps: 3              # IBRL: n-step returns (nstep 3)
  tau: 0.01
  policy_noise: 0.1
  noise_clip: 0.3
  exploration_noise: 0.1
  actor_mode: ibrl        # ibrl | ibrl_soft
replay_buffer:
  size: 50000            # transitions; IBRL repo: replay_buffer_size 500 (episodes: its replay stores whole
                         # episodes) of 100 steps. Runs before 2026-12-16 used 100000.
eval:
  every_frames: 2000
  episodes: 5
logger:
  backend: csv            # csv | tensorboard | wandb | "" (off)
  exp_name: ibrl
  log_dir: outputs/rl
device: cpu             # cpu | cuda | cuda:N | auto (CUDA where there is one): networks and sampled
                        # batches; the simulators, reward transforms and replay storage stay on the CPU
threads: 1
