# Behaviour cloning alone: the policy IBRL pre-trains (recipes/ibrl's bc block: 2000 steps, batch 256, lr 1e-4,
# a 256x256 tanh MLP with torch's init) trained on the demos only, no reward, no environment interaction. The
# reward-free baseline of the reward-hacking table (docs/experiments/reward-hacking.md).
#   python recipes/bc/bc.py demos.path=outputs/demos/metaworld_drawer-open env.seed=0
# The trained policy is evaluated eval.rounds times, eval.episodes held-out GT episodes each, on the evaluation
# env the RL recipes use (env.seed + 10000): round i is logged at frame eval.frames[i], the frame of the RL
# cells' i-th evaluation, and sees the same initial states, so "the last two evaluations" compare like for like.
defaults:
  - bc_schema           # recipes/common/schema.py: every key typed; an unknown key or a wrong type is an error
  - base                  # recipes/common/conf/base.yaml: the env, reward and logger groups, demos, eval, device
  - _self_
network:
  hidden: [256, 256]
bc:
  steps: 2000             # IBRL's pre-training
  lr: 1.0e-4
  batch_size: 256
optim:
  n_steps: 3              # the transitions' layout only (BC reads observation and action)
  gamma: 0.99
eval:
  episodes: 20
  total_frames: 10000     # the RL cells' budget: evaluations at the first batch (100) and every every_frames
  every_frames: 2500
  first_frames: 100
logger:
  exp_name: bc_ibrl
