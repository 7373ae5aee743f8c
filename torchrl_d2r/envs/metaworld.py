"""MetaWorld v3 tasks as fixed-length TorchRL environments."""
from __future__ import annotations

from typing import Unpack

import numpy as np

from torchrl_d2r.extras import require
from torchrl_d2r.envs._base import FixedLengthSimEnv, SimEnvOptions

__all__ = ["MetaWorldEnv", "IBRL_CORNER2_POS"]

# IBRL's MetaWorld wrapper moves the corner2 camera here; the official Demo2Reward code scores
# frames rendered by that wrapper, so this is what the paper's critic saw.
IBRL_CORNER2_POS = (0.75, 0.075, 0.7)


class MetaWorldEnv(FixedLengthSimEnv):
    """A MetaWorld v3 task (goal observable, goal and object positions resampled every reset).

    Defaults follow IBRL's MetaWorld setup: 100 policy steps with action repeat 2 (200 simulator
    steps; the scripted box-close policy needs ~120 simulator steps), no early termination.

    Args:
        scene: MetaWorld v3 scene name, e.g. ``"box-close-v3"``.

    Keyword Args:
        seed: seeds the goal/object sampling; the same seed gives the same sequence of episodes.
        ibrl_camera: move ``corner2`` to IBRL's pose (what the paper's critic saw).
        **kwargs: see :class:`~torchrl_d2r.envs._base.FixedLengthSimEnv`.

    Examples:
        >>> env = MetaWorldEnv("box-close-v3", max_steps=100, action_repeat=2, seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "success"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        scene: str,
        *,
        seed: int | None = None,
        ibrl_camera: bool = True,
        max_steps: int = 100,
        action_repeat: int = 2,
        **options: Unpack[SimEnvOptions],
    ) -> None:
        mujoco = require("mujoco", what="MetaWorld tasks")
        require("metaworld", what="MetaWorld tasks")
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        key = f"{scene}-goal-observable"
        if key not in ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE:
            raise ValueError(f"MetaWorldEnv: unknown MetaWorld v3 scene {scene!r}.")
        self.scene = scene
        self._mw = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[key](seed=0 if seed is None else seed)
        # Resample the goal every reset from the env's own seeded generator, as IBRL does.
        self._mw._freeze_rand_vec = False
        self._mw.seeded_rand_vec = True
        # Step raises once curr_path_length reaches max_path_length; we own the episode length.
        self._mw.max_path_length = max_steps * action_repeat + 1
        model = self._mw.model
        self._cam_names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        if ibrl_camera:
            model.cam_pos[self._cam_names.index("corner2")] = IBRL_CORNER2_POS
        super().__init__(max_steps=max_steps, action_repeat=action_repeat, **options)
        self._apply_render_options(model)
        self._last_obs: np.ndarray | None = None

    @property
    def camera_names(self) -> list[str]:
        return list(self._cam_names)

    @property
    def state_dim(self) -> int:
        return int(self._mw.observation_space.shape[0])

    @property
    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        space = self._mw.action_space
        return space.low, space.high

    @property
    def sim_env(self):
        """The wrapped MetaWorld environment (for scripted policies and inspection)."""
        return self._mw

    @property
    def last_sim_obs(self) -> np.ndarray:
        """The last float64 observation MetaWorld returned (what its scripted policies read)."""
        if self._last_obs is None:
            raise RuntimeError("MetaWorldEnv: call reset() before reading last_sim_obs.")
        return self._last_obs

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._mw.seed(int(seed))

    def _sim_reset(self) -> np.ndarray:
        obs, _ = self._mw.reset()
        self._last_obs = obs
        return obs

    def _sim_step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        obs, _, _, _, info = self._mw.step(np.clip(action, -1.0, 1.0))
        self._last_obs = obs
        for key in self.info_keys:
            if key not in info:
                raise KeyError(f"MetaWorldEnv: info key {key!r} not reported by {self.scene}; "
                               f"it reports {sorted(info)}.")
            self._info[key] = float(info[key])
        return obs, bool(info["success"] > 0.5)

    def _mj_model_data(self) -> tuple:
        return self._mw.model, self._mw.data

    def _orient(self, camera: str, img: np.ndarray) -> np.ndarray:
        if camera.startswith("corner"):
            # MetaWorld's corner cameras are mounted upside down: rotate 180 degrees (a vertical
            # flip alone would mirror the scene).
            return img[::-1, ::-1]
        return img

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._close_renderers()
        if getattr(self, "_mw", None) is not None:
            self._mw.close()
        super().close(raise_if_closed=raise_if_closed)
