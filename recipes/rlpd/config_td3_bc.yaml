# RLPD+BC: config_td3.yaml (the IBRL repo's MetaWorld RLPD) plus an imitation term in the actor loss,
# bc_coef * ||pi(s) - a_demo||^2 on the demo half of every batch (the IBRL repo's add_bc_loss, bc_loss_coef
# 0.1). A documented deviation from the paper's RLPD: with one reward at the fixed last step and no early
# termination, the TD3 actor alone never follows the demos through the approach phase, so their value never
# propagates back; this term fixes that (docs/experiments/reward-hacking.md).
#   python recipes/rlpd/rlpd.py --config-name config_td3_bc demos.path=outputs/demos/metaworld_drawer-open
# torch's default init instead of the repo's orthogonal one: on a fixed buffer it carries the demos' value back
# about twice as fast at this width (docs/experiments/reward-hacking.md, "Demo value propagation").
defaults:
  - config_td3
  - _self_
network:
  init: uniform
optim:
  bc_coef: 0.1
logger:
  exp_name: rlpd_td3_bc
