"""RoboMimic human demonstrations (HDF5) to the project's LeRobot layout, by replaying simulator states.

RoboMimic's files store, per demo, the flattened MuJoCo state before every action (``states``),
the actions, and the scene XML (``model_file``), but images only in the "image" variants and not
at the critic's 224 px. Setting each stored state in robosuite and rendering reproduces the
frames exactly as the simulator shows them, and ``_check_success()`` on the next state gives the
ground-truth label.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.data.collect import CollectResult, policy_image_key
from torchrl_d2r.data.lerobot_io import (
    DONE_KEY,
    IMAGE_PREFIX,
    REWARD_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    demo_features,
    write_lerobot_dataset,
    write_sidecar,
)
from torchrl_d2r.envs import CameraConfig
from torchrl_d2r.envs.robosuite import RobosuiteEnv, fresh_observations
from torchrl_d2r.envs.tasks import ROBOSUITE_TASKS, get_task_info
from torchrl_d2r.extras import require

__all__ = ["convert_robomimic", "read_robomimic_env_name"]


def _demo_keys(data) -> list[str]:
    keys = [k for k in data.keys() if re.fullmatch(r"demo_\d+", k)]
    return sorted(keys, key=lambda k: int(k.split("_")[1]))  # demo_2 before demo_10


def _open_hdf5(hdf5: str | Path):
    """``h5py.File(hdf5, "r")``, with errors that name the file and what is wrong with it."""
    h5py = require("h5py", what="reading RoboMimic HDF5 files")
    path = Path(hdf5)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file. Pass a RoboMimic HDF5 file, e.g. can/ph/low_dim_v15.hdf5.")
    if not h5py.is_hdf5(path):
        raise ValueError(f"{path}: not an HDF5 file (no HDF5 signature; a truncated download, or another format). "
                         "convert-robomimic reads RoboMimic's HDF5 demo files, e.g. can/ph/low_dim_v15.hdf5.")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"{path}: an HDF5 file h5py cannot open ({err}); it may be truncated or damaged. "
                         "Download it again.") from None


def read_robomimic_env_name(hdf5: str | Path) -> str:
    """The robosuite environment a RoboMimic file was recorded in (``data.attrs["env_args"]``)."""
    with _open_hdf5(hdf5) as f:
        if "data" not in f or "env_args" not in f["data"].attrs:
            raise ValueError(
                f"{hdf5} is not a RoboMimic dataset: it needs a 'data' group with an 'env_args' attribute "
                "(RoboMimic's HDF5 schema)."
            )
        return json.loads(f["data"].attrs["env_args"])["env_name"]


def convert_robomimic(
    hdf5: str | Path,
    out: str | Path,
    *,
    critic_camera: str = "agentview",
    critic_size: int = 224,
    policy_camera: str | None = None,
    policy_size: int = 84,
    max_demos: int | None = None,
    shadows: bool = True,
    progress: bool = True,
) -> CollectResult:
    """Converts a RoboMimic HDF5 file into a LeRobot v3 dataset with the layout of ``d2r collect``.

    Row ``t`` of an episode is rendered at the stored state ``states[t]``; ``next.success[t]`` is
    robosuite's ``_check_success()`` at ``states[t + 1]`` (for the last row: after replaying the
    last action from the last state). Demos keep their recorded length and their order
    (``demo_0, demo_1, ...``), which the held-out test split relies on.

    Args:
        hdf5: the RoboMimic file (e.g. ``can/ph/low_dim_v15.hdf5``).
        out: a new dataset folder.

    Keyword Args:
        critic_camera: critic view (``agentview`` in the official code).
        critic_size: its size.
        policy_camera: also record this camera as the policy view (``policy_size`` px).
        policy_size: size of the policy view.
        max_demos: convert only the first ones.
        shadows: render shadows.
        progress: progress bar.

    Raises:
        ValueError: not a RoboMimic file, an environment other than PickPlaceCan/NutAssemblySquare,
            or a demo without ``states``/``actions``.
    """

    if Path(out).exists():  # before building the simulator and replaying anything
        raise FileExistsError(f"{out} already exists; LeRobot datasets are written into a new folder. Choose "
                              "another folder, or remove it (`d2r convert-robomimic --overwrite` replaces a dataset).")
    env_name = read_robomimic_env_name(hdf5)
    by_scene = {scene: name for name, scene in ROBOSUITE_TASKS.items()}
    if env_name not in by_scene:
        raise ValueError(
            f"{hdf5}: recorded in robosuite's {env_name!r}; supported RoboMimic tasks are {sorted(by_scene)}."
        )
    info = get_task_info(f"robosuite/{by_scene[env_name]}")
    policy = CameraConfig(policy_camera, policy_size) if policy_camera else None
    env = RobosuiteEnv(env_name, critic_camera=CameraConfig(critic_camera, critic_size), policy_camera=policy,
                       shadows=shadows)
    sim_env = env.sim_env
    images = {critic_camera: critic_size}
    if policy is not None:
        images[policy_image_key(policy_camera, policy_size)] = policy_size

    def episodes(f):
        keys = _demo_keys(f["data"])[:max_demos]
        if not keys:
            raise ValueError(f"{hdf5}: no demos ('data/demo_<i>' groups) found.")
        for key in tqdm(keys, desc=f"replaying {Path(hdf5).name}", disable=not progress):
            demo = f["data"][key]
            for field in ("states", "actions"):
                if field not in demo:
                    raise ValueError(f"{hdf5}: {key} has no {field!r} dataset; it is needed to replay the demo.")
            states, actions = demo["states"][()], demo["actions"][()].astype(np.float32)
            if "model_file" in demo.attrs:
                sim_env.reset()
                sim_env.reset_from_xml_string(sim_env.edit_model_xml(demo.attrs["model_file"]))
                env._apply_render_options(sim_env.sim.model._model)
            sim_env.sim.reset()
            rows: dict[str, list] = {}
            success_at: list[bool] = []
            for t, state in enumerate(states):
                sim_env.sim.set_state_from_flattened(state)
                sim_env.sim.forward()
                obs = fresh_observations(sim_env)
                rows.setdefault(STATE_KEY, []).append(env._state(obs))
                for role, img in env.render_cameras().items():
                    cam = env.cameras[role]
                    name = cam.camera if role == "critic_pixels" else policy_image_key(cam.camera, cam.size)
                    rows.setdefault(IMAGE_PREFIX + name, []).append(img.numpy())
                success_at.append(bool(sim_env._check_success()))
            sim_env.step(actions[-1])
            success_next = success_at[1:] + [bool(sim_env._check_success())]
            T = len(states)
            done = np.zeros((T, 1), bool)
            done[-1] = True
            success = np.array(success_next, bool).reshape(T, 1)
            yield {
                **{k: np.stack(v) for k, v in rows.items()},
                "action": actions,
                SUCCESS_KEY: success,
                REWARD_KEY: (success & done).astype(np.float32),
                DONE_KEY: done,
            }

    try:
        with _open_hdf5(hdf5) as f:
            n = len(_demo_keys(f["data"])[:max_demos])
            path = write_lerobot_dataset(
                out,
                episodes(f),
                features=demo_features(env.state_dim, int(env.action_spec.shape[-1]), images),
                fps=int(sim_env.control_freq),
                instruction=info.instruction,
                robot_type="panda",
            )
        write_sidecar(
            path,
            {
                "task": info.name,
                "instruction": info.instruction,
                "critic_camera": critic_camera,
                "source": f"robomimic {Path(hdf5).name} replayed in robosuite {env_name}",
                "num_episodes": n,
            },
        )
    finally:
        env.close(raise_if_closed=False)
    return CollectResult(path, accepted=n, rejected=0, attempts=n)
