# A MetaWorld task (torchrl_d2r.envs.make_env), state-based by default.
task: metaworld/assembly
max_steps: 100          # policy steps (action repeat 2 inside the env)
pixels: false           # state-based by default
shadows: true           # critic-camera shadows (off: ~3.5x faster rendering, a different image)
time_feature: false     # append t / max_steps to the state (the value of an end-only reward depends on t)
seed: 0
