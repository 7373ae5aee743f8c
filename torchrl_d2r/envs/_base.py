"""A fixed-length TorchRL environment over a MuJoCo simulator, with named cameras and GT success."""
from __future__ import annotations

import abc
import atexit
import sys
import weakref
from dataclasses import dataclass
from typing import Literal, TypedDict

import cv2
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_d2r.envs.gl import ensure_headless_gl

__all__ = ["RewardMode", "REWARD_MODES", "CameraConfig", "FixedLengthSimEnv", "SimEnvOptions"]

# Envs holding GL renderers. Closing them before interpreter teardown avoids EGL tracebacks from
# renderers garbage-collected after the EGL display is gone (an env the user never closed).
_LIVE_RENDERING_ENVS: weakref.WeakSet = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_live_renderers() -> None:
    for env in list(_LIVE_RENDERING_ENVS):
        try:
            env._close_renderers()
        except Exception as err:  # noqa: BLE001 - best effort at interpreter exit: say what failed, go on
            print(f"torchrl_d2r: closing {type(env).__name__}'s renderers at exit failed: {type(err).__name__}: {err}",
                  file=sys.stderr)


def _track_renderers(env: FixedLengthSimEnv) -> None:
    global _ATEXIT_REGISTERED
    if not _ATEXIT_REGISTERED:
        # Registered after mujoco's GL module (imported with the first renderer) registered its own
        # teardown: atexit runs last-in first-out, so renderers close while the display still exists.
        atexit.register(_close_live_renderers)
        _ATEXIT_REGISTERED = True
    _LIVE_RENDERING_ENVS.add(env)


RewardMode = Literal["none", "gt_sparse", "gt_step"]
REWARD_MODES: tuple[str, ...] = ("none", "gt_sparse", "gt_step")


@dataclass(frozen=True)
class CameraConfig:
    """One image observation: which camera, and at which square size.

    Args:
        camera: the simulator's camera name.
        size: height and width in pixels.
    """

    camera: str
    size: int


class SimEnvOptions(TypedDict, total=False):
    """The keyword arguments every simulated task passes to :class:`FixedLengthSimEnv` unchanged, listed once: the
    tasks take them as ``**options: Unpack[SimEnvOptions]`` (their own defaults, such as ``max_steps`` and
    ``action_repeat``, stay in their signatures). See :class:`FixedLengthSimEnv` for what each means."""

    reward_mode: RewardMode
    policy_camera: CameraConfig | None
    critic_camera: CameraConfig | None
    shadows: bool
    reflections: bool
    info_keys: tuple[str, ...]
    device: torch.device | str


class FixedLengthSimEnv(EnvBase):
    """Base class of the simulated tasks: fixed-length episodes, GT success, optional pixels.

    Episodes last exactly ``max_steps`` policy steps (each ``action_repeat`` simulator steps) and
    never terminate early: ``truncated`` (and ``done``) is set at the last step only, as in the
    IBRL/Demo2Reward setting where the reward is given once at the end of the episode.

    Keys written (observation keys appear at the root after reset and under ``"next"`` after a
    step):

    - ``"observation"``: the proprioceptive/state vector (float32).
    - ``"pixels"``: the policy camera, ``uint8`` ``[size, size, 3]`` (if ``policy_camera``).
    - ``"critic_pixels"``: the critic camera, ``uint8`` ``[size, size, 3]`` (if ``critic_camera``).
    - ``"success"``: the simulator's own success signal at this step (bool ``[1]``).
    - ``"step_count"``: policy steps taken so far in the episode (int64 ``[1]``).
    - ``"reward"``: see ``reward_mode``.

    Args:
        reward_mode: ``"none"`` writes 0 (a reward transform fills it in later), ``"gt_sparse"``
            writes 1 at the last step if the task is solved then (0 elsewhere), ``"gt_step"``
            writes the success signal at every step.
        max_steps: episode length in policy steps.
        action_repeat: simulator steps per policy step (the action is repeated).
        policy_camera: the policy's image observation, or ``None`` for state only.
        critic_camera: the critic's image observation, or ``None``.
        shadows: keep shadows when rendering. Turning them off is ~3x faster on a CPU renderer but
            changes what the critic sees, so it is on by default.
        reflections: keep specular reflections (same trade-off as ``shadows``).
        info_keys: simulator diagnostics to expose as ``("info", key)`` float observations (MetaWorld's
            ``grasp_success``, ``near_object``, ``obj_to_target``, ...; 0 at reset). Subclasses fill
            ``self._info`` in ``_sim_step``.
        device: the device of the output tensors.
    """

    def __init__(
        self,
        *,
        reward_mode: RewardMode = "none",
        max_steps: int,
        action_repeat: int = 1,
        policy_camera: CameraConfig | None = None,
        critic_camera: CameraConfig | None = None,
        shadows: bool = True,
        reflections: bool = True,
        info_keys: tuple[str, ...] = (),
        device: torch.device | str = "cpu",
    ) -> None:
        if reward_mode not in REWARD_MODES:
            raise ValueError(f"{type(self).__name__}: unknown reward_mode {reward_mode!r}; use one of {REWARD_MODES}.")
        if max_steps < 1 or action_repeat < 1:
            raise ValueError(
                f"{type(self).__name__}: max_steps and action_repeat must be >= 1, got {max_steps}, {action_repeat}."
            )
        super().__init__(device=device, batch_size=torch.Size([]))
        self.reward_mode = reward_mode
        self.max_steps = int(max_steps)
        self.action_repeat = int(action_repeat)
        self.shadows = shadows
        self.reflections = reflections
        self.info_keys = tuple(info_keys)
        self._info: dict[str, float] = {k: 0.0 for k in self.info_keys}
        self.cameras: dict[str, CameraConfig] = {}
        for key, cam in (("pixels", policy_camera), ("critic_pixels", critic_camera)):
            if cam is not None:
                self._check_camera(cam.camera)
                self.cameras[key] = cam
        if self.cameras:
            ensure_headless_gl()  # fails here, at construction, when no GL context can work
        self._renderers: dict[int, tuple] = {}  # size -> (model, mujoco.Renderer)
        self._critic_steps: frozenset[int] | None = None  # None: render the critic camera at every step
        self._t = 0
        self._make_specs()

    def render_critic_only_at(self, steps) -> None:
        """Renders the critic camera only at these step counts (0 = the reset frame); at other steps
        ``"critic_pixels"`` is all zeros. For an episode-end reward over fixed-length episodes the frames the
        critic reads are known in advance (``subsample_indices(max_steps + 1, 5)``), so the other renders —
        the dominant cost of collection with a 224 px critic view — are skipped. ``None`` renders every step.
        """
        if steps is None:
            self._critic_steps = None
            return
        steps = frozenset(int(t) for t in steps)
        if "critic_pixels" not in self.cameras:
            raise ValueError(f"{type(self).__name__}: no critic camera to render on demand (critic_pixels=False).")
        bad = [t for t in steps if not 0 <= t <= self.max_steps]
        if bad:
            raise ValueError(f"{type(self).__name__}: critic render steps {sorted(bad)} are outside "
                             f"[0, {self.max_steps}].")
        self._critic_steps = steps

    # ---- what a simulator must provide -------------------------------------------------------
    @property
    @abc.abstractmethod
    def camera_names(self) -> list[str]:
        """The cameras this scene has."""

    @property
    @abc.abstractmethod
    def state_dim(self) -> int:
        """Size of the state vector."""

    @property
    @abc.abstractmethod
    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Low and high bounds of the action."""

    @abc.abstractmethod
    def _sim_reset(self) -> np.ndarray:
        """Resets the simulator, returns the state vector."""

    @abc.abstractmethod
    def _sim_step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """One simulator step: returns the state vector and the success signal."""

    @abc.abstractmethod
    def _mj_model_data(self) -> tuple:
        """The simulator's current ``(mujoco.MjModel, mujoco.MjData)``."""

    def _orient(self, camera: str, img: np.ndarray) -> np.ndarray:
        """Turns a raw MuJoCo render of ``camera`` upright (identity unless a camera is mounted oddly)."""
        return img

    # ---- specs --------------------------------------------------------------------------------
    def _check_camera(self, camera: str) -> None:
        if camera not in self.camera_names:
            raise ValueError(
                f"{type(self).__name__}: unknown camera {camera!r}. Valid cameras: {', '.join(self.camera_names)}."
            )

    def _make_specs(self) -> None:
        low, high = self.action_bounds
        self.action_spec = Bounded(
            low=torch.as_tensor(low, dtype=torch.float32),
            high=torch.as_tensor(high, dtype=torch.float32),
            shape=(len(low),),
            dtype=torch.float32,
            device=self.device,
        )
        obs = {
            "observation": Unbounded(shape=(self.state_dim,), dtype=torch.float32, device=self.device),
            "success": Binary(n=1, shape=(1,), dtype=torch.bool, device=self.device),
            "step_count": Bounded(low=0, high=self.max_steps, shape=(1,), dtype=torch.int64, device=self.device),
        }
        for key, cam in self.cameras.items():
            obs[key] = Bounded(low=0, high=255, shape=(cam.size, cam.size, 3), dtype=torch.uint8, device=self.device)
        if self.info_keys:
            obs["info"] = Composite(
                {k: Unbounded(shape=(1,), dtype=torch.float32, device=self.device) for k in self.info_keys},
                device=self.device,
            )
        self.observation_spec = Composite(obs, device=self.device)
        self.reward_spec = Bounded(low=0.0, high=1.0, shape=(1,), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=Binary(n=1, shape=(1,), dtype=torch.bool, device=self.device),
            terminated=Binary(n=1, shape=(1,), dtype=torch.bool, device=self.device),
            truncated=Binary(n=1, shape=(1,), dtype=torch.bool, device=self.device),
            device=self.device,
        )

    # ---- rendering ----------------------------------------------------------------------------
    def _render_camera(self, camera: str, size: int, *, segmentation: bool = False) -> np.ndarray:
        """An upright, unmirrored image from ``camera``: ``uint8 [size, size, 3]``, or with
        ``segmentation`` MuJoCo's ``int32 [size, size, 2]`` (object id, object type) per pixel."""
        import mujoco

        model, data = self._mj_model_data()
        entry = self._renderers.get(size)
        if entry is None or entry[0] is not model:
            # Created on first use, so that building an env (e.g. ParallelEnv's metadata copy in the
            # parent process) opens no GL context; rebuilt if the simulator replaced its model.
            if entry is not None:
                entry[1].close()
            ensure_headless_gl()  # mujoco may have been imported before torchrl_d2r chose EGL
            entry = self._renderers[size] = (model, mujoco.Renderer(model, height=size, width=size))
            _track_renderers(self)
        renderer = entry[1]
        if segmentation:
            renderer.enable_segmentation_rendering()
        try:
            renderer.update_scene(data, camera=camera)
            img = renderer.render()
        finally:
            if segmentation:
                renderer.disable_segmentation_rendering()
        return np.ascontiguousarray(self._orient(camera, img))

    def _close_renderers(self) -> None:
        for _, renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def _apply_render_options(self, model) -> None:
        """Shadows and reflections off (speed), if asked. Call once the MuJoCo model exists."""
        if not self.shadows:
            model.light_castshadow[:] = 0
        if not self.reflections:
            model.mat_reflectance[:] = 0

    def render_cameras(self) -> dict[str, torch.Tensor]:
        """Renders every configured camera; one render per camera, resized for smaller views."""
        out: dict[str, torch.Tensor] = {}
        cache: dict[str, np.ndarray] = {}
        cameras = dict(self.cameras)
        if self._critic_steps is not None and self._t not in self._critic_steps and "critic_pixels" in cameras:
            size = cameras.pop("critic_pixels").size
            out["critic_pixels"] = torch.zeros(size, size, 3, dtype=torch.uint8)
        # Render each camera once at the largest requested size: a resize is ~100x cheaper than a
        # second render on a CPU renderer.
        largest: dict[str, int] = {}
        for cam in cameras.values():
            largest[cam.camera] = max(largest.get(cam.camera, 0), cam.size)
        for key, cam in cameras.items():
            if cam.camera not in cache:
                cache[cam.camera] = self._render_camera(cam.camera, largest[cam.camera])
            img = cache[cam.camera]
            if img.shape[0] != cam.size:
                img = cv2.resize(img, (cam.size, cam.size), interpolation=cv2.INTER_AREA)
            out[key] = torch.from_numpy(np.ascontiguousarray(img))
        return out

    # ---- EnvBase ------------------------------------------------------------------------------
    def _observation(self, state: np.ndarray, success: bool) -> dict[str, torch.Tensor]:
        obs = {
            "observation": torch.as_tensor(state, dtype=torch.float32),
            "success": torch.tensor([bool(success)]),
            "step_count": torch.tensor([self._t], dtype=torch.int64),
        }
        obs.update(self.render_cameras())
        if self.info_keys:
            obs["info"] = {k: torch.tensor([float(self._info.get(k, 0.0))], dtype=torch.float32)
                           for k in self.info_keys}
        return obs

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        state = self._sim_reset()
        self._info = {k: 0.0 for k in self.info_keys}
        self._t = 0
        false = torch.zeros(1, dtype=torch.bool)
        return TensorDict(
            {**self._observation(state, False), "done": false, "terminated": false.clone(), "truncated": false.clone()},
            batch_size=[],
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._t >= self.max_steps:
            raise RuntimeError(
                f"{type(self).__name__}: the episode ended after {self.max_steps} steps; call reset() first."
            )
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64)
        for _ in range(self.action_repeat):
            state, success = self._sim_step(action)
        self._t += 1
        last = self._t == self.max_steps
        # The GT reward and the step count are the env's own outputs, not TorchRL transforms: "gt_sparse" pays the
        # success at the fixed last step, which SuccessReward (every step's success) does not express, and the
        # fixed length is the simulator episode's contract (stepping past it is refused above), which StepCounter
        # (a transform that truncates a longer env) would only mirror. "gt_step" is exactly
        # SuccessReward(success_key="success") over reward_mode="none" (tests/test_envs.py).
        if self.reward_mode == "gt_step":
            reward = float(success)
        elif self.reward_mode == "gt_sparse":
            reward = float(success and last)
        else:
            reward = 0.0
        truncated = torch.tensor([last])
        return TensorDict(
            {
                **self._observation(state, success),
                "reward": torch.tensor([reward], dtype=torch.float32),
                "done": truncated,
                "terminated": torch.zeros(1, dtype=torch.bool),
                "truncated": truncated.clone(),
            },
            batch_size=[],
            device=self.device,
        )
