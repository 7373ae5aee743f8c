# What every recipe's config starts from (recipes/<algo>/config*.yaml: `defaults: [base, _self_]`): the env,
# reward and logger groups, the demos, the evaluation protocol, checkpoints and the device. Each key is
# overridden as before, e.g. env.task=metaworld/drawer-open reward.source=strict reward.fn_rate=0.31
# logger.log_dir=... demos.path=...; a group's option swaps the whole block (logger=tensorboard).
defaults:
  - env: metaworld
  - reward: sources
  - logger: csv
demos:
  path: ???               # a LeRobot dataset from `d2r collect`
  num_demos: 3
  terminal_at_end: true
collector:                # each recipe's collector block adds its frames; these pick TorchRL's collector
  kind: sync              # sync (this process) | multi_sync | multi_async | ray (torchrl's collectors). With a VLM
                          # server and free cores: multi_async, num_workers = free cores (1.8x frames/s at 4 on 2
                          # idle cores, 0.6x on busy ones); sync keeps seeded runs exact (docs/performance.md)
  num_workers: 1          # env workers (1 for sync)
  ray_address: null       # ray: a running cluster ("auto" or host:port); null starts a local instance
eval:
  every_frames: 2000
  episodes: 5
checkpoint:
  every_frames: null      # also checkpoint every this many frames (null: at the end only)
  replay_buffer: true     # save the replay buffer beside checkpoint.pt (<run>/replay_buffer/): resuming needs it
  resume: null            # a run directory (or its checkpoint.pt) to continue, in a new run directory
device: cpu             # cpu | cuda | cuda:N | auto (CUDA where there is one): networks and sampled
                        # batches; the simulators, reward transforms and replay storage stay on the CPU
threads: 1
