"""Helpers the episode-end reward transforms share: their reward timings, per-env views of a batched
tensordict, the partial-reset mask, the reward spec they write, and how they keep episode state (independent
in clones, saved in ``state_dict``; the env-only ones refuse replay-buffer data)."""
from __future__ import annotations

import copy
from typing import Any, Literal, get_args

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec

__all__ = ["RewardTiming", "REWARD_TIMINGS", "EpisodeState", "per_env", "reset_mask", "unit_reward_spec"]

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


class EpisodeState:
    """Mixin for transforms that keep state across steps in plain Python/torch attributes (frame buffers,
    counters, random generators), named in ``_state_attrs``.

    - :meth:`clone` gives the copy its own state: TorchRL's ``Transform.clone`` copies ``__dict__``
      shallowly, so a clone would otherwise share (and bump) the original's containers.
    - The state is the module's extra state: ``state_dict()`` holds it (under ``..._extra_state``) and
      ``load_state_dict`` restores it, so a checkpointed env resumes its episodes, counts and random draws.
    - With ``_env_only = True`` the transform refuses replay-buffer data (:meth:`forward`) with an error saying
      why: its decisions depend on per-episode state that only an env's reset/step sequence builds.
    """

    _state_attrs: tuple[str, ...] = ()
    _env_only: bool = False

    def clone(self):
        other = super().clone()
        for name in self._state_attrs:
            other.__dict__[name] = copy.deepcopy(self.__dict__[name])
        return other

    def get_extra_state(self) -> dict[str, Any]:
        return {name: copy.deepcopy(self.__dict__[name]) for name in self._state_attrs}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        unknown = set(state) - set(self._state_attrs)
        if unknown:
            raise KeyError(f"{type(self).__name__}: unknown state {sorted(unknown)} in the state dict; this "
                           f"transform keeps {list(self._state_attrs)}.")
        for name, value in state.items():
            self.__dict__[name] = copy.deepcopy(value)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._env_only:
            raise NotImplementedError(
                f"{type(self).__name__} works inside an env only (TransformedEnv(env, {type(self).__name__}(...))): "
                "it decides from per-episode state built by the env's reset and step calls, which replay-buffer "
                "samples of independent transitions do not carry. Compute it while collecting, and store its "
                "outputs with the transitions.")
        return super().forward(tensordict)
