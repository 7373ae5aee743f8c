# No scalar logs (checkpoint.pt, summary.json and episodes.jsonl are still written in the run directory).
backend: ""
exp_name: ???           # set by each recipe config (ibrl, rlpd, rlpd_td3, ...)
log_dir: outputs/rl
