# RLPD's SAC (config.yaml) with the settings its authors use for sparse-reward tasks (ikostrikov/rlpd README:
# Adroit binary and AntMaze): no entropy term in the Q backup, a small initial temperature, and 5000 uniform-random
# steps before learning (start_training 5000). With one 0/1 reward at the last of 100 steps, the entropy backup
# of config.yaml dominates the targets early on. Still UTD 20 (optim.updates_per_batch=2000 for one 100-step
# episode per batch): expensive on a CPU, lower it for CPU runs and say so.
#   python recipes/rlpd/rlpd.py --config-name config_sac_sparse demos.path=outputs/demos/metaworld_drawer-open
defaults:
  - config
  - _self_
collector:
  warmup_episodes: 50     # 5000 random steps (RLPD: start_training 5000)
optim:
  backup_entropy: false
  alpha_init: 0.1
logger:
  exp_name: rlpd_sac_sparse
