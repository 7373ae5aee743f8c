"""Helpers the episode-end reward transforms share: their reward timings, per-env views of a batched
tensordict, the partial-reset mask, and the reward spec they write."""
from __future__ import annotations

from typing import Literal, get_args

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec

__all__ = ["RewardTiming", "REWARD_TIMINGS", "per_env", "reset_mask", "unit_reward_spec"]

# when a reward transform decides: once, at the episode's last step, or at every step
RewardTiming = Literal["episode_end", "per_step"]
REWARD_TIMINGS: tuple[str, ...] = get_args(RewardTiming)


def per_env(transform, td: TensorDictBase, key: NestedKey, hint: str = "") -> torch.Tensor:
    """``td[key]`` with the env batch dims flattened into one: ``[n_envs, *feature_shape]``.

    Raises:
        KeyError: the key is missing (naming the transform, the key and ``hint``).
    """
    value = td.get(key, None)
    if value is None:
        raise KeyError(f"{transform}: '{key}' not found in tensordict {td}{hint}")
    return value.reshape(-1, *value.shape[td.ndim:])


def reset_mask(tensordict: TensorDictBase | None, n: int) -> torch.Tensor:
    """Which of ``n`` envs a reset call resets: all, or those flagged in ``"_reset"`` (partial resets)."""
    mask = None if tensordict is None else tensordict.get("_reset", None)
    return torch.ones(n, dtype=torch.bool) if mask is None else mask.reshape(n, -1).any(-1).cpu()


def unit_reward_spec(reward_spec: TensorSpec, key: NestedKey, low: float = 0.0, high: float = 1.0) -> TensorSpec:
    """The reward spec with ``key`` a float reward in [low, high] (default [0, 1]; a Composite full spec, or
    the leaf spec)."""
    if isinstance(reward_spec, Composite):
        reward_spec[key] = Bounded(low, high, shape=(*reward_spec.shape, 1), dtype=torch.float32,
                                   device=reward_spec.device)
        return reward_spec
    return Bounded(low, high, shape=reward_spec.shape, dtype=torch.float32, device=reward_spec.device)
