"""Scripted MetaWorld demonstrations, recorded as a LeRobot v3 dataset."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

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
from torchrl_d2r.extras import require

__all__ = ["CollectResult", "collect_scripted_demos", "rollout_scripted_episode", "policy_image_key"]


@dataclass
class CollectResult:
    """What :func:`collect_scripted_demos` did.

    Args:
        path: the dataset folder.
        accepted: episodes written.
        rejected: episodes rolled out but not written (last frame not a success).
        attempts: episodes rolled out in all.
    """

    path: Path
    accepted: int
    rejected: int
    attempts: int


def policy_image_key(camera: str, size: int) -> str:
    """The feature suffix of the policy view (the critic view is just the camera name)."""
    return f"{camera}_{size}"


def rollout_scripted_episode(env, policy) -> dict[str, np.ndarray]:
    """One fixed-length episode of a MetaWorld scripted policy, as LeRobot columns.

    Row ``t`` holds the observation at ``s_t``, the action ``a_t`` and the GT ``next.*`` signals
    after it (see :mod:`torchrl_d2r.data.lerobot_io`). ``a_t`` is the action the simulator executed: the
    scripted policies emit actions far outside [-1, 1] (up to ~7 on stick-pull) that MetaWorld clips, and a
    learner acting in the action space must see the clipped one.
    """
    low, high = env.action_spec.space.low.numpy(), env.action_spec.space.high.numpy()
    td = env.reset()
    rows: dict[str, list] = {}
    image_keys = {k: cam for k, cam in env.cameras.items()}
    for t in range(env.max_steps):
        action = np.clip(np.asarray(policy.get_action(env.last_sim_obs), dtype=np.float32), low, high)
        rows.setdefault(STATE_KEY, []).append(td["observation"].numpy())
        for key, cam in image_keys.items():
            name = cam.camera if key == "critic_pixels" else policy_image_key(cam.camera, cam.size)
            rows.setdefault(IMAGE_PREFIX + name, []).append(td[key].numpy())
        td["action"] = torch.from_numpy(action)
        nxt = env.step(td)["next"]
        rows.setdefault("action", []).append(action)
        rows.setdefault(SUCCESS_KEY, []).append(nxt["success"].numpy())
        rows.setdefault(REWARD_KEY, []).append(nxt["reward"].numpy())
        rows.setdefault(DONE_KEY, []).append(nxt["done"].numpy())
        td = nxt
    return {k: np.stack(v) for k, v in rows.items()}


def collect_scripted_demos(
    task: str,
    num_episodes: int,
    out: str | Path,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    policy_pixels: bool = False,
    policy_size: int = 84,
    critic_size: int = 224,
    keep_failures: bool = False,
    max_attempts: int | None = None,
    shadows: bool = True,
    render: str = "successes",
    progress: bool = True,
) -> CollectResult:
    """Rolls out MetaWorld's official scripted policy and writes a LeRobot v3 dataset.

    Episodes have the task's fixed length (100 policy steps, action repeat 2) and are not cut at
    success. Only episodes whose last frame is a success are written unless ``keep_failures``.

    Args:
        task: a MetaWorld task, e.g. ``"metaworld/box-close"``.
        num_episodes: episodes to write.
        out: a new dataset folder.

    Keyword Args:
        seed: seeds the env; the same seed gives the same dataset.
        max_steps: episode length in policy steps (default: the task's, 100 for MetaWorld).
        policy_pixels: also record the policy camera (same camera, ``policy_size`` px).
        policy_size: size of the policy view.
        critic_size: size of the critic view.
        keep_failures: write every episode, successful or not.
        max_attempts: give up after this many episodes (default ``10 * num_episodes``).
        shadows: render shadows.
        render: ``"successes"`` (default): roll each attempt out without cameras and render only those that end
            in success, replayed from the same reset (the same frames as rendering while rolling, at a fraction
            of the cost when the scripted policy fails often); ``"always"``: render every attempt as it rolls.
            ``keep_failures`` renders every attempt.
        progress: progress bar.

    Raises:
        ValueError: a task without a scripted policy (robosuite: use ``d2r convert-robomimic``).
        RuntimeError: fewer than ``num_episodes`` successes within ``max_attempts``.
    """
    require("metaworld", what="scripted MetaWorld demos")
    from metaworld.policies import ENV_POLICY_MAP

    # the envs layer imports torchrl.envs (0.6 s): reading demos does not pay for it, only recording them
    from torchrl_d2r.envs import get_task_info, make_env
    info = get_task_info(task)
    if info.suite != "metaworld":
        raise ValueError(
            f"{task}: there is no scripted policy for robosuite tasks. Download RoboMimic's human demos "
            "(an HDF5 file) and convert them: `d2r convert-robomimic FILE.hdf5 --out DIR`."
        )
    if num_episodes < 1:
        raise ValueError(f"collect_scripted_demos: num_episodes must be >= 1, got {num_episodes}.")
    if Path(out).exists():  # before building the env and rolling anything out
        raise FileExistsError(f"{out} already exists; LeRobot datasets are written into a new folder. Choose "
                              "another folder, or remove it (`d2r collect --overwrite` replaces a dataset).")
    if render not in ("successes", "always"):
        raise ValueError(f"collect_scripted_demos: render must be 'successes' or 'always', got {render!r}.")
    env = make_env(task, critic_pixels=True, critic_size=critic_size, pixels=policy_pixels,
                   policy_size=policy_size, reward_mode="gt_sparse", seed=seed, shadows=shadows,
                   max_steps=max_steps)
    # The scout rolls each attempt out without cameras; only an episode that ends in success is rolled out again
    # on the rendering env, from the same reset (both envs are seeded alike and reset once per attempt; the
    # simulator and the scripted policy are deterministic, and a replay that does not end as its scout did is an
    # error, not a silently different demo).
    scout = None if render == "always" or keep_failures else make_env(
        task, reward_mode="gt_sparse", seed=seed, max_steps=max_steps)
    policy = ENV_POLICY_MAP[info.scene]()
    max_attempts = max_attempts or 10 * num_episodes
    stats = {"accepted": 0, "rejected": 0, "attempts": 0}

    def episodes():
        bar = tqdm(total=num_episodes, desc=f"collecting {task}", disable=not progress)
        while stats["accepted"] < num_episodes:
            if stats["attempts"] >= max_attempts:
                bar.close()
                raise RuntimeError(
                    f"{task}: only {stats['accepted']} of {stats['attempts']} scripted episodes ended in success "
                    f"(needed {num_episodes}). Raise `max_attempts`, or pass keep_failures=True."
                )
            stats["attempts"] += 1
            if scout is not None:
                scouted = bool(rollout_scripted_episode(scout, policy)[SUCCESS_KEY][-1].item())
                if not scouted:
                    env.reset()  # keeps the rendering env's resets in step with the scout's
                    stats["rejected"] += 1
                    bar.set_postfix(rejected=stats["rejected"])
                    continue
            ep = rollout_scripted_episode(env, policy)
            if scout is not None and not bool(ep[SUCCESS_KEY][-1].item()):
                raise RuntimeError(f"{task}: attempt {stats['attempts']} succeeded without rendering and failed "
                                   "when replayed with the cameras; the simulator is not deterministic here. "
                                   "Collect with render=always.")
            if not keep_failures and not bool(ep[SUCCESS_KEY][-1].item()):
                stats["rejected"] += 1
                bar.set_postfix(rejected=stats["rejected"])
                continue
            stats["accepted"] += 1
            bar.update(1)
            yield ep
        bar.close()

    images = {info.critic_camera: critic_size}
    if policy_pixels:
        images[policy_image_key(info.critic_camera, policy_size)] = policy_size
    dt = env.sim_env.dt * env.action_repeat
    try:
        path = write_lerobot_dataset(
            out,
            episodes(),
            features=demo_features(env.state_dim, int(env.action_spec.shape[-1]), images),
            fps=max(1, round(1.0 / dt)),
            instruction=info.instruction,
            robot_type="sawyer",
        )
        write_sidecar(
            path,
            {
                "task": task,
                "instruction": info.instruction,
                "critic_camera": info.critic_camera,
                "max_steps": env.max_steps,
                "action_repeat": env.action_repeat,
                "seed": seed,
                "source": "metaworld scripted policy",
                "keep_failures": keep_failures,
                "num_episodes": stats["accepted"],
                "rejected": stats["rejected"],
                "attempts": stats["attempts"],
            },
        )
    finally:
        env.close(raise_if_closed=False)
        if scout is not None:
            scout.close(raise_if_closed=False)
    return CollectResult(path, stats["accepted"], stats["rejected"], stats["attempts"])
