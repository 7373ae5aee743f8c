"""Demo2Reward inside LeRobot: a LeRobot reward-model type, ``"demo2reward"``.

Importing this package registers :class:`~torchrl_d2r.lerobot_plugin.configuration_demo2reward.Demo2RewardConfig`
with LeRobot's reward-model registry, so a LeRobot user gets the critic from LeRobot's own factory:

    >>> import torchrl_d2r.lerobot_plugin  # doctest: +SKIP
    >>> from lerobot.rewards import make_reward_model, make_reward_model_config  # doctest: +SKIP
    >>> cfg = make_reward_model_config("demo2reward", critic="Qwen/Qwen3-VL-8B-Instruct",  # doctest: +SKIP
    ...                                instruction="run:outputs/runs/box-close")
    >>> rewards = make_reward_model(cfg).predict_reward(batch)  # doctest: +SKIP

The module names follow LeRobot's plugin convention (``configuration_<name>`` / ``modeling_<name>``), by which its
factory finds the model class of a registered config. Before lerobot 0.7 the method is ``compute_reward(batch)``.
"""
from __future__ import annotations

from torchrl_d2r.lerobot_plugin.configuration_demo2reward import Demo2RewardConfig

__all__ = ["Demo2RewardConfig"]
