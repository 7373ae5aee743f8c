"""The time fraction ``t / max_steps`` appended to a vector observation.

With one reward at the fixed last step and no early termination (the paper's RL setting), the value of a state
depends on how many steps are left: an open drawer at step 40 and at step 99 are worth different amounts, and a
time-blind critic sees one aliased value. Appending ``t / max_steps`` makes the problem Markov (Pardo et al.,
"Time Limits in Reinforcement Learning", 2018).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["TimeFeature"]


class TimeFeature(Transform):
    """Appends ``step_count / max_steps`` to the last dimension of a vector observation.

    Works in a ``TransformedEnv`` (reset and step) and on replay data (``transform(td)`` updates the root and,
    where present, the ``"next"`` observation), so demos loaded from a dataset that recorded ``step_count`` get
    the same feature as the env's observations.

    Args:
        max_steps: the fixed episode length.

    Keyword Args:
        step_key: the step counter (the envs here write ``"step_count"``; TorchRL's ``StepCounter`` too).
        observation_key: the vector observation to extend.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_d2r.envs import make_env
        >>> env = TransformedEnv(make_env("metaworld/drawer-open", max_steps=10), TimeFeature(10))
        >>> td = env.rollout(10)
        >>> td["observation"].shape[-1], td["next", "observation"][-1, -1].item()
        (40, 1.0)
    """

    def __init__(self, max_steps: int, *, step_key: NestedKey = "step_count",
                 observation_key: NestedKey = "observation") -> None:
        if max_steps < 1:
            raise ValueError(f"TimeFeature: max_steps must be >= 1, got {max_steps}.")
        super().__init__(in_keys=[step_key, observation_key], out_keys=[observation_key])
        self.max_steps = int(max_steps)
        self.step_key = step_key
        self.observation_key = observation_key

    def _append(self, td: TensorDictBase) -> TensorDictBase:
        step = td.get(self.step_key, None)
        obs = td.get(self.observation_key, None)
        if step is None or obs is None:
            missing = [k for k, v in ((self.step_key, step), (self.observation_key, obs)) if v is None]
            raise KeyError(f"{self}: {missing} not in the tensordict (keys: {sorted(map(str, td.keys()))}). The env "
                           "must write a step counter: add torchrl's StepCounter before this transform.")
        frac = step.to(obs.dtype).reshape(*obs.shape[:-1], 1) / self.max_steps
        td.set(self.observation_key, torch.cat([obs, frac], -1))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._append(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._append(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Replay data: the root observation, and ``("next", observation)`` when there is one."""
        self._append(tensordict)
        if "next" in tensordict.keys():
            self._append(tensordict.get("next"))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec[self.observation_key]
        observation_spec[self.observation_key] = Unbounded(shape=(*spec.shape[:-1], spec.shape[-1] + 1),
                                                           dtype=spec.dtype, device=spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(max_steps={self.max_steps}, observation_key={self.observation_key!r})"
