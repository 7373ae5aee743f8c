"""A tiny, fast, seeded env with everything the reward transforms read (a test double, not a simulator).

Each episode lasts ``max_steps`` steps. At reset the env's own generator (seeded by ``set_seed``) draws whether
the episode grasps (``("info", "grasp_success")`` turns on at step 2) and whether it succeeds (``"success"`` on
from step ``max_steps - 1``; only grasping episodes succeed). The critic camera ``"critic_pixels"`` (uint8
8x8x3) is as bright as the episode is far along, fully bright at success, so the brightness VLM double says
"1" exactly on successful final frames. It writes ``step_count`` (for ``TimeFeature``) and ends with
``terminated`` at the last step.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["EpisodeEnv", "make_episode_env"]


class EpisodeEnv(EnvBase):
    """The env of this module's docstring: ``max_steps`` steps an episode; ``p_grasp`` / ``p_success`` the chances
    that an episode grasps and that a grasping one succeeds (drawn at reset from the env's seeded generator)."""

    def __init__(self, max_steps: int = 4, seed: int = 0, *, p_grasp: float = 0.7, p_success: float = 0.5):
        super().__init__(batch_size=torch.Size([]))
        self.max_steps, self.p_grasp, self.p_success = max_steps, p_grasp, p_success
        self.observation_spec = Composite(
            observation=Unbounded((3,)),
            success=Binary(n=1, shape=(1,), dtype=torch.bool),
            info=Composite(grasp_success=Unbounded((1,))),
            critic_pixels=Bounded(0, 255, (8, 8, 3), dtype=torch.uint8),
            step_count=Bounded(0, max_steps, (1,), dtype=torch.int64),
        )
        self.action_spec = Bounded(-1.0, 1.0, (2,))
        self.reward_spec = Unbounded((1,))
        self._set_seed(seed)
        self._t, self._grasp, self._succeed = 0, False, False

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _obs(self) -> TensorDict:
        t, T = self._t, self.max_steps
        grasp = self._grasp and t >= 2
        success = self._succeed and t >= T - 1
        brightness = 255 if success else 20 + int(180 * t / T)  # never blank (the VLM transform checks)
        return TensorDict({
            "observation": torch.tensor([t / T, float(grasp), float(success)]),
            "success": torch.tensor([success]),
            "info": {"grasp_success": torch.tensor([float(grasp)])},
            "critic_pixels": torch.full((8, 8, 3), brightness, dtype=torch.uint8),
            "step_count": torch.tensor([t]),
        }, [])

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._t = 0
        self._grasp = bool(self._rng.random() < self.p_grasp)
        self._succeed = self._grasp and bool(self._rng.random() < self.p_success)
        out = self._obs()
        out.update({"done": torch.tensor([False]), "terminated": torch.tensor([False])})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._t += 1
        end = self._t >= self.max_steps
        out = self._obs()
        out.update({"reward": torch.zeros(1), "done": torch.tensor([end]), "terminated": torch.tensor([end])})
        return out


def make_episode_env(max_steps: int = 4, seed: int = 0, transform_factory=None):
    """The env, behind ``transform_factory()`` when given (module level, so spawned workers can build it)."""
    from torchrl.envs import TransformedEnv

    env = EpisodeEnv(max_steps, seed)
    return env if transform_factory is None else TransformedEnv(env, transform_factory())
