# RLPD on a MetaWorld task with a chosen reward source. RLPD's own sizes (256x256, 10 LayerNorm heads, min over
# a random pair) are small enough for a CPU; its UTD of 20 is optim.updates_per_batch = 20 x frames_per_batch.
# config_td3.yaml: the RLPD the Demo2Reward paper ran in simulation (the IBRL repo's TD3 baseline).
agent: sac                # sac: RLPD's SAC | td3: the IBRL repo's RLPD baseline (see config_td3.yaml)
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
  num_heads: 10
  num_min_heads: 2
  init: uniform           # uniform (torch's default) | orthogonal
collector:
  total_frames: 20000
  frames_per_batch: 100   # one episode
  init_random_frames: 0
  kind: sync              # sync (this process) | multi_sync | multi_async | ray (torchrl's collectors). With a VLM
                          # server and free cores: multi_async, num_workers = free cores (1.8x frames/s at 4 on 2
                          # idle cores, 0.6x on busy ones); sync keeps seeded runs exact (docs/performance.md)
  num_workers: 1          # env workers (1 for sync)
  ray_address: null       # ray: a running cluster ("auto" or host:port); null starts a local instance
  warmup_episodes: 0      # uniform-random episodes put in the online buffer before RL (not counted in frames)
optim:
  lr: 3.0e-4
  batch_size: 256
  updates_per_batch: 2000 # UTD 20 with 100-frame batches
  gamma: 0.99
  n_steps: 1              # RLPD: 1-step targets
  tau: 0.005
  backup_entropy: true
  alpha_init: 1.0
  offline_fraction: 0.5   # the 50/50 demo/online batch
  actor_clamp: hard       # unused by SAC (its actions are tanh-squashed)
  bc_coef: 0.0            # the imitation term exists for the TD3 agent only (config_td3_bc.yaml)
replay_buffer:
  size: 100000
eval:
  every_frames: 2000
  episodes: 5
logger:
  backend: csv            # csv | tensorboard | wandb | "" (off)
  exp_name: rlpd
  log_dir: outputs/rl
device: cpu             # cpu | cuda | cuda:N | auto (CUDA where there is one): networks and sampled
                        # batches; the simulators, reward transforms and replay storage stay on the CPU
threads: 1
