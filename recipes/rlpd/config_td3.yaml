# The RLPD the Demo2Reward paper ran in simulation ("we use [IBRL's] implementation of IBRL and RLPD"): the
# IBRL repository's baseline (release/cfgs/metaworld/rlpd.yaml) — IBRL's TD3 agent without the BC policy
# (act_method "rl", use_bc 0), half of every batch from the demos (mix_rl_rate 0.5), n-step 3, one update
# every 2 env steps, constant exploration noise 0.1, 50 uniform-random warm-up episodes, and its MetaWorld
# Q-network: 2 heads, min of both in the target, the actor loss and acting; orthogonal weights, zero biases; a
# straight-through clamp of the actor loss's noisy action. Networks CPU-sized (256 wide; the repo: 1024).
# Runs before 2026-12-16 used IBRL's 10-head state Q-network and torch's init: network.num_heads=10
# network.num_min_heads=2 network.init=uniform optim.actor_clamp=hard.
# config_td3_bc.yaml adds the imitation term that makes it learn in the paper's episode-end setting.
#   python recipes/rlpd/rlpd.py --config-name config_td3 demos.path=outputs/demos/metaworld_box-close
defaults:
  - rlpd_td3_schema           # recipes/common/schema.py: every key typed; an unknown key or a wrong type is an error
  - base                  # recipes/common/conf/base.yaml: the env, reward and logger groups, demos, eval, checkpoint, device
  - _self_
agent: td3
network:
  hidden: [256, 256]
  latent: 50
  num_heads: 2            # IBRL repo, MetaWorld Q-network (rl/critic.py): 2 heads, min of both
  num_min_heads: null     # null: min over all heads
  init: orthogonal        # orthogonal (IBRL's orth_weight_init, zero biases) | uniform (torch's default)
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
  autocast: null          # bfloat16: updates under torch.autocast (faster with AVX512-BF16/AMX or a GPU; new numbers)
  policy_noise: 0.1
  noise_clip: 0.3
  exploration_noise: 0.1  # IBRL repo: stddev_max = stddev_min = 0.1
  offline_fraction: 0.5   # mix_rl_rate 0.5
  actor_clamp: straight_through  # IBRL's TruncatedNormal clamp | hard (no gradient past ±1)
  bc_coef: 0.0            # > 0: RLPD+BC, lambda * ||pi(s) - a_demo||^2 on the batch's demo rows
  actor_q_norm: null      # TD3+BC's alpha (2.5): the actor's Q term as -alpha * Q / mean|Q| (per-step rewards)
replay_buffer:
  size: 50000            # transitions; IBRL repo: replay_buffer_size 500 (episodes: its replay stores whole
                         # episodes) of 100 steps. Runs before 2026-12-16 used 100000.
logger:
  exp_name: rlpd_td3
