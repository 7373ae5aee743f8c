# IBRL on a MetaWorld task with a chosen reward source. Defaults are CPU-sized (256-wide nets; IBRL's state
# Q-network: 10 heads, min over a random pair); IBRL's reference sizes for GPU users: network.hidden=[1024,1024],
# and network.num_heads=2 network.num_min_heads=null for its pixel Q-network (min(Q1, Q2)).
defaults:
  - ibrl_schema           # recipes/common/schema.py: every key typed; an unknown key or a wrong type is an error
  - base                  # recipes/common/conf/base.yaml: the env, reward and logger groups, demos, eval, checkpoint, device
  - _self_
network:
  hidden: [256, 256]
  latent: 50              # pixels: the encoder's output features (DrQ trunk)
  num_heads: 10            # IBRL's state Q-network (MultiFcQ); 2 heads did not learn in 13k frames (docs/objectives.md)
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
optim:
  lr: 1.0e-4
  batch_size: 256
  updates_per_batch: 50   # IBRL: one update every 2 env steps
  gamma: 0.99
  n_steps: 3              # IBRL: n-step returns (nstep 3)
  tau: 0.01
  autocast: null          # bfloat16: updates under torch.autocast (faster with AVX512-BF16/AMX or a GPU; new numbers)
  policy_noise: 0.1
  noise_clip: 0.3
  exploration_noise: 0.1
  actor_mode: ibrl        # ibrl | ibrl_soft
replay_buffer:
  size: 50000            # transitions; IBRL repo: replay_buffer_size 500 (episodes: its replay stores whole
                         # episodes) of 100 steps. Runs before 2026-12-16 used 100000.
logger:
  exp_name: ibrl
