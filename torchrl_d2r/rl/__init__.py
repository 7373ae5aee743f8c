"""The RL layer: what wires the reward models, envs and replay data into TorchRL training.

- :mod:`torchrl_d2r.rl.reward_sources`: reward sources by name (GT, confusion-model critics, the VLM critic, the
  registered reward models) and the training env that carries one (:func:`make_reward_env`);
- :mod:`torchrl_d2r.rl.transitions`: episodes (rollouts, collector batches, demos) as the learners' flat n-step
  transitions with TED keys;
- :mod:`torchrl_d2r.rl.collectors`: TorchRL's single, multi-process and Ray collectors, with episodes labeled by
  the reward model in the trainer;
- :mod:`torchrl_d2r.rl.rollouts`: held-out evaluation, warm-up episodes, the episode log;
- :mod:`torchrl_d2r.rl.run_files`: an RL run folder's file names (``summary.json``, ``episodes.jsonl``);
- :mod:`torchrl_d2r.rl.report`: ``d2r report`` on an RL run, from its files alone.

The recipes (``recipes/``) build their training loops from these. The frame-index rule
(:mod:`torchrl_d2r.frame_indices`) stays at the package root: the critics, the envs and the data read it too, and
it depends on nothing.
"""
from __future__ import annotations
