"""robosuite (RoboMimic) tasks as fixed-length TorchRL environments: Panda, OSC pose control."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Unpack

import numpy as np

from torchrl_d2r.extras import require
from torchrl_d2r.envs._base import FixedLengthSimEnv, SimEnvOptions

__all__ = ["RobosuiteEnv", "ensure_numba_kernels_compiled", "fresh_observations", "make_robosuite_sim"]

_WARM_MARKER = ".torchrl_d2r_numba_warm"


def make_robosuite_sim(scene: str, *, render: bool, **env_kwargs):
    """The raw robosuite environment in RoboMimic's configuration (Panda, OSC_POSE delta, 20 Hz).

    Args:
        scene: robosuite environment name (``"PickPlaceCan"``, ``"NutAssemblySquare"``).

    Keyword Args:
        render: open an offscreen renderer.
        **env_kwargs: override any ``robosuite.make`` argument.
    """
    robosuite = require("robosuite", what="robosuite's RoboMimic tasks")
    from robosuite.controllers import load_composite_controller_config

    kwargs = dict(
        robots="Panda",
        controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
        has_renderer=False,
        has_offscreen_renderer=render,
        use_camera_obs=False,
        use_object_obs=True,
        ignore_done=True,
        reward_shaping=False,
        control_freq=20,
        # Keep one MuJoCo model across resets (RoboMimic's own setting when not rendering live):
        # a hard reset rebuilds the model and every renderer each episode.
        hard_reset=False,
    )
    kwargs.update(env_kwargs)
    return robosuite.make(scene, **kwargs)


def fresh_observations(sim_env) -> dict:
    """robosuite's observations of the simulator's current state, after setting a state by hand.

    Object observables relative to the gripper read the gripper pose from an observation cache that
    the same pass refills, so a single forced pass after a state jump mixes in the previous state's
    gripper pose. A second pass reads the refreshed cache.
    """
    sim_env._get_observations(force_update=True)
    return sim_env._get_observations(force_update=True)


def _numba_cache_dir() -> Path:
    import robosuite

    return Path(robosuite.__file__).parent / "utils" / "__pycache__"


def _warm_up() -> None:
    sim = make_robosuite_sim("PickPlaceCan", render=False)
    sim.reset()
    for _ in range(3):
        sim.step(np.zeros(sim.action_spec[0].shape))
    sim.close()


def ensure_numba_kernels_compiled() -> None:
    """Compiles robosuite's numba kernels once, in a process with no GL context.

    If numba compiles robosuite's kernels after an EGL/OSMesa context exists, offscreen frames
    come back as noise. A child process with no renderer compiles them into numba's on-disk cache,
    which every later process loads instead of compiling. A marker beside the cache records that
    this was done for this robosuite install.
    """
    from robosuite import macros

    if not (macros.ENABLE_NUMBA and macros.CACHE_NUMBA) or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    cache = _numba_cache_dir()
    if (cache / _WARM_MARKER).exists():
        return
    subprocess.run(
        [sys.executable, "-c", "from torchrl_d2r.envs.robosuite import _warm_up; _warm_up()"],
        check=True,
        capture_output=True,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
    )
    try:
        cache.mkdir(parents=True, exist_ok=True)
        (cache / _WARM_MARKER).touch()
    except OSError as err:  # a read-only install cannot cache kernels: compiling here would render noise
        raise RuntimeError(
            f"robosuite's numba cache {cache} is not writable, so its kernels would be compiled after the "
            "renderer starts and frames would be noise. Make it writable, or set NUMBA_DISABLE_JIT=1."
        ) from err


class RobosuiteEnv(FixedLengthSimEnv):
    """A robosuite manipulation task in RoboMimic's setting (Panda arm, OSC pose deltas, 20 Hz).

    The state vector is robosuite's ``robot0_proprio-state`` followed by ``object-state``. Success
    is the task's own ``_check_success()``. Initial object placements are drawn from a generator
    seeded by ``seed``.

    Args:
        scene: robosuite environment name.

    Keyword Args:
        seed: seeds the initial-state sampling.
        **kwargs: see :class:`~torchrl_d2r.envs._base.FixedLengthSimEnv`.
    """

    def __init__(
        self,
        scene: str,
        *,
        seed: int | None = None,
        max_steps: int = 200,
        action_repeat: int = 1,
        **options: Unpack[SimEnvOptions],
    ) -> None:
        if options.get("info_keys"):
            raise ValueError(f"RobosuiteEnv: info_keys={options['info_keys']!r}, but robosuite's tasks expose no "
                             "simulator diagnostics here (MetaWorld's tasks do); leave info_keys out.")
        render = options.get("policy_camera") is not None or options.get("critic_camera") is not None
        if render:
            ensure_numba_kernels_compiled()
        self.scene = scene
        # we render with our own mujoco.Renderer; robosuite's offscreen renderer would be a second GL context
        self._sim = make_robosuite_sim(scene, render=False, horizon=max_steps * action_repeat + 1)
        self._rng = np.random.default_rng(seed)
        self._obs_keys = ("robot0_proprio-state", "object-state")
        obs = self._sim.reset()
        self._state_dim = int(sum(np.shape(obs[k])[0] for k in self._obs_keys))
        super().__init__(max_steps=max_steps, action_repeat=action_repeat, **options)
        self._apply_render_options(self._sim.sim.model._model)

    @property
    def camera_names(self) -> list[str]:
        return list(self._sim.sim.model.camera_names)

    @property
    def state_dim(self) -> int:
        return self._state_dim

    @property
    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._sim.action_spec

    @property
    def sim_env(self):
        """The wrapped robosuite environment."""
        return self._sim

    def _state(self, obs: dict) -> np.ndarray:
        return np.concatenate([np.asarray(obs[k], dtype=np.float32) for k in self._obs_keys])

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _sim_reset(self) -> np.ndarray:
        # robosuite's placement samplers draw from the global numpy generator: seed it from ours
        # for this reset only, and leave the caller's global stream as it was.
        saved = np.random.get_state()
        np.random.seed(int(self._rng.integers(2**31 - 1)))
        try:
            obs = self._sim.reset()
        finally:
            np.random.set_state(saved)
        self._apply_render_options(self._sim.sim.model._model)  # reset may rebuild the model
        return self._state(obs)

    def _sim_step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        obs, _, _, _ = self._sim.step(action)
        return self._state(obs), bool(self._sim._check_success())

    def _mj_model_data(self) -> tuple:
        return self._sim.sim.model._model, self._sim.sim.data._data

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._close_renderers()
        if getattr(self, "_sim", None) is not None:
            self._sim.close()
            self._sim = None
        super().close(raise_if_closed=raise_if_closed)
