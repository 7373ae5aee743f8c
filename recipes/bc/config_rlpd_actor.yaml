# RLPD+BC's actor trained on the demos alone: its network (256x256 tanh MLP, torch's init, as config_td3_bc),
# with the imitation term only, on the demo half of RLPD+BC's batch (128 rows), for as many actor updates as an
# RL cell makes (50 per 100-frame batch: 5000 for 10k frames; set bc.steps=7500 for assembly's 15k).
#   python recipes/bc/bc.py --config-name config_rlpd_actor demos.path=outputs/demos/metaworld_assembly
defaults:
  - config
  - _self_
bc:
  steps: 5000
  batch_size: 128
logger:
  exp_name: bc_rlpd_actor
