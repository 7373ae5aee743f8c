"""torchrl_d2r: Demo2Reward — a frozen VLM as a reliable reward for robot RL, TorchRL-native.

The pipeline runs vlm → critics → transforms for the reward, data → optim for the instruction, and
envs + objectives (+ the recipes, outside the package) for the RL. Subpackages:

- :mod:`torchrl_d2r.envs` — MetaWorld and robosuite tasks as TorchRL environments, with the critic's camera.
- :mod:`torchrl_d2r.data` — LeRobot v3 demonstrations (scripted collection, RoboMimic conversion), demo replay
  buffers, and the prefix-clip dataset D_sub used to optimize the critic's instruction.
- :mod:`torchrl_d2r.vlm` — VLM backends: transformers in process, OpenAI-compatible servers (vLLM, SGLang), the
  score cache, ``d2r serve``'s minimal server and ``d2r tiny-vlm``'s tiny random-weight Qwen3-VL.
- :mod:`torchrl_d2r.critics` — reward models on a clip: the VLM success detector (VLM-SD), its ablations, the
  baselines (ICL, GVL, RoboReward, RoboCLIP) and their registry by name.
- :mod:`torchrl_d2r.transforms` — TorchRL transforms: the reward model as an env reward, confusion-model
  critics, the reward-hacking monitor, the time feature.
- :mod:`torchrl_d2r.optim` — Demo2Reward itself: the meta-critic loop that optimizes the instruction on D_sub,
  its objective, the evaluation of instructions and reward models, and the run plots.
- :mod:`torchrl_d2r.objectives` — IBRL, RLPD and ensemble TD3 as TorchRL loss modules, and their networks.
- :mod:`torchrl_d2r.testing` — honest test doubles (VLM backends, envs, fault-injecting servers) for tests and
  benchmarks, as :mod:`torchrl.testing` is for TorchRL.
- :mod:`torchrl_d2r.rl` — the RL layer: :mod:`~torchrl_d2r.rl.reward_sources` (reward sources by name and the
  training env that carries one), :mod:`~torchrl_d2r.rl.collectors` (TorchRL's single, multi-process and Ray
  collectors, with episodes labeled by the reward model in the trainer), :mod:`~torchrl_d2r.rl.rollouts`
  (evaluation, warm-up, episode logs), :mod:`~torchrl_d2r.rl.run_files` (an RL run's file names) and
  :mod:`~torchrl_d2r.rl.report` (its HTML page: what its reward paid that GT did not).
- :mod:`torchrl_d2r.lerobot_plugin` — Demo2Reward inside LeRobot: the ``"demo2reward"`` reward-model type that
  LeRobot's ``make_reward_model_config`` / ``make_reward_model`` build once it is imported.

Modules: :mod:`torchrl_d2r.frame_indices` (the frame-index rule, dependency-free), :mod:`torchrl_d2r.run_files` (an
optimize run directory's files: their names, JSON readers and writers; dependency-free),
:mod:`torchrl_d2r.extras` (which extra installs an optional dependency: the simulators and ray are extras, the
core imports without them) and
:mod:`torchrl_d2r.cli` (the ``d2r`` command line, which calls the library and keeps none of its logic). The
recipes' hydra glue lives beside them in ``recipes/common/``.
"""
from __future__ import annotations

import os

# Headless rendering for MuJoCo (MetaWorld, robosuite): EGL works with Mesa's llvmpipe on machines
# with no display or GPU. It must be set before mujoco is first imported, by any subpackage.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"

__all__ = ["__version__"]
