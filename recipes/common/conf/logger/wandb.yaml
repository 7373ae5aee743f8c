# TorchRL's wandb logger (torchrl.record.loggers.get_logger), a run directory per run under log_dir.
backend: wandb
exp_name: ???           # set by each recipe config (ibrl, rlpd, rlpd_td3, ...)
log_dir: outputs/rl
