# RLPD on a MetaWorld task with a chosen reward source. RLPD's own sizes (256x256, 10 LayerNorm heads, min over
# a random pair) are small enough for a CPU; its UTD of 20 is optim.updates_per_batch = 20 x frames_per_batch.
# config_td3.yaml: the RLPD the Demo2Reward paper ran in simulation (the IBRL repo's TD3 baseline).
defaults:
  - rlpd_sac_schema           # recipes/common/schema.py: every key typed; an unknown key or a wrong type is an error
  - base                  # recipes/common/conf/base.yaml: the env, reward and logger groups, demos, eval, checkpoint, device
  - _self_
agent: sac                # sac: RLPD's SAC | td3: the IBRL repo's RLPD baseline (see config_td3.yaml)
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
  warmup_episodes: 0      # uniform-random episodes put in the online buffer before RL (not counted in frames)
optim:
  lr: 3.0e-4
  batch_size: 256
  updates_per_batch: 2000 # UTD 20 with 100-frame batches
  gamma: 0.99
  n_steps: 1              # RLPD: 1-step targets
  tau: 0.005
  autocast: null          # bfloat16: updates under torch.autocast (faster with AVX512-BF16/AMX or a GPU; new numbers)
  backup_entropy: true
  alpha_init: 1.0
  offline_fraction: 0.5   # the 50/50 demo/online batch
  actor_clamp: hard       # unused by SAC (its actions are tanh-squashed)
  bc_coef: 0.0            # the imitation term exists for the TD3 agent only (config_td3_bc.yaml)
replay_buffer:
  size: 100000
logger:
  exp_name: rlpd
