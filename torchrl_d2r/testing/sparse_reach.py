"""A tiny deterministic sparse-reward task for learning tests: the paper's RL setting in miniature.

``SparseReachEnv``: a point in the plane starts at a random spot of the lower-left square and must *be* at the
goal at the fixed last step — reward 1 there if it is, 0 at every other step, no early termination (the
Demo2Reward RL setting: one reward, at the end of a fixed-length episode). The observation is the position and
the time fraction ``t / horizon``. It is a test double for MetaWorld, not a benchmark.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["SparseReachEnv", "ScriptedReach", "scripted_policy", "GOAL"]

GOAL = (0.6, 0.6)


class SparseReachEnv(EnvBase):
    """x_{t+1} = clip(x_t + step · a_t); reward ``1`` at step ``horizon`` iff ‖x − goal‖ < radius.

    Keys: ``observation`` ``[x, y, t/horizon]``, ``success`` (at the goal now), ``reward``, ``done`` /
    ``truncated`` at the horizon (``terminated`` never: the recipes' ``terminal_at_end`` decides that).
    """

    def __init__(self, *, horizon: int = 8, step: float = 0.3, radius: float = 0.25, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.horizon, self.step_size, self.radius = horizon, step, radius
        self.max_steps = horizon
        self.goal = torch.tensor(GOAL)
        self.observation_spec = Composite(observation=Unbounded(shape=(3,)), success=Binary(n=1, shape=(1,),
                                                                                            dtype=torch.bool))
        self.action_spec = Bounded(-torch.ones(2), torch.ones(2), shape=(2,))
        self.reward_spec = Unbounded(shape=(1,))
        self.done_spec = Composite(done=Binary(n=1, shape=(1,), dtype=torch.bool),
                                   terminated=Binary(n=1, shape=(1,), dtype=torch.bool),
                                   truncated=Binary(n=1, shape=(1,), dtype=torch.bool))
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = torch.Generator().manual_seed(int(seed or 0))

    def _obs(self) -> TensorDict:
        success = (self._x - self.goal).norm() < self.radius
        return TensorDict(observation=torch.cat([self._x, torch.tensor([self._t / self.horizon])]),
                          success=success.reshape(1))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._x = -1.0 + 0.5 * torch.rand(2, generator=self._rng)
        self._t = 0
        false = torch.zeros(1, dtype=torch.bool)
        return self._obs().update(done=false, terminated=false.clone(), truncated=false.clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict["action"].clamp(-1, 1)
        self._x = (self._x + self.step_size * a).clamp(-1.5, 1.5)
        self._t += 1
        out = self._obs()
        last = torch.tensor([self._t >= self.horizon])
        out.update(reward=(out["success"] & last).float(), done=last, truncated=last.clone(),
                   terminated=torch.zeros(1, dtype=torch.bool))
        return out


class ScriptedReach(torch.nn.Module):
    """The demonstrator: heads straight for the goal at full speed, then holds still on it."""

    def __init__(self, step: float = 0.3) -> None:
        super().__init__()
        self.step = step

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return ((torch.tensor(GOAL) - observation[..., :2]) / self.step).clamp(-1, 1)


def scripted_policy(step: float = 0.3) -> TensorDictModule:
    """:class:`ScriptedReach` as a policy module (``observation`` -> ``action``)."""
    return TensorDictModule(ScriptedReach(step), in_keys=["observation"], out_keys=["action"])
