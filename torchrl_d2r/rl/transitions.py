"""Episodes -> the flat transitions the learners train on: TED keys, terminal flags, n-step returns, demos."""
from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_d2r.data.demo_buffer import read_demo_transitions
from torchrl_d2r.data.lerobot_io import IMAGE_PREFIX, dataset_features, read_sidecar
from torchrl_d2r.transforms import REWARD_TIMINGS, TimeFeature

__all__ = ["transition_keys", "to_training_data", "demo_transitions", "check_demo_actions"]


def transition_keys(pixels: bool, *, n_steps: int = 1) -> list:
    """The TED keys the learners read; demos and online data are cut to these so they share one buffer.
    With ``n_steps > 1`` the keys include ``steps_to_next_obs``, which TorchRL's TD(0) estimator reads to
    discount the bootstrap by γ^n."""
    obs = ["observation"] + (["pixels"] if pixels else [])
    keys = [*obs, "action", *[("next", k) for k in obs], ("next", "reward"), ("next", "done"),
            ("next", "terminated")]
    return keys + (["steps_to_next_obs"] if n_steps > 1 else [])


def to_training_data(td: TensorDictBase, keys: list, *, terminal_at_end: bool = True, n_steps: int = 1,
                     gamma: float = 0.99) -> TensorDictBase:
    """Flat transitions with ``keys`` from whole episodes (a rollout, a collector batch, or demos end to end).

    With ``terminal_at_end`` the last step of a fixed-length episode is terminal for learning (no bootstrap
    past it): the reward is given once, at that step, and the episode really ends there. With ``n_steps > 1``
    each transition becomes an n-step one (IBRL uses 3) by :class:`torchrl.data.postprocs.MultiStep`, applied
    per episode so no window crosses an episode boundary; the data must then end with a finished episode.

    Why not torchrl's :class:`~torchrl.envs.transforms.MultiStepTransform` (the replay-buffer form of the same
    n-step rule): on the same whole episodes it gives the same discounted rewards, ``steps_to_next_obs`` and
    n-step next observations, but (measured in ``tests/test_transitions.py``) (1) it leaves the done flags of a
    window's first step, so the n - 1 windows per episode that reach its last step are not terminal and would
    bootstrap from the terminal observation — the patch in ``_n_step`` below; and (2) as an ``extend``-time
    transform it holds back the last ``n_steps`` transitions of every ``extend`` until the next one, so the
    demos and each collected batch would enter the buffer late (and the last batch never).

    Args:
        td: whole episodes, any batch shape (flattened).
        keys: the keys to keep (:func:`transition_keys`).

    Keyword Args:
        terminal_at_end: the episode's last step is terminal.
        n_steps: the n of the n-step returns (1: one-step transitions).
        gamma: their discount.

    Examples:
        >>> keys = transition_keys(False, n_steps=3)
        >>> out = to_training_data(rollout, keys, n_steps=3, gamma=0.99)  # doctest: +SKIP
    """
    flat = td.reshape(-1)
    if terminal_at_end:
        flat = flat.clone(False)
        flat["next", "terminated"] = flat["next", "done"].clone()
    if n_steps > 1:
        flat = _n_step(flat, n_steps, gamma)
    return flat.select(*keys).clone()


def _n_step(flat: TensorDictBase, n_steps: int, gamma: float) -> TensorDictBase:
    from torchrl.data.postprocs import MultiStep

    done = flat["next", "done"].reshape(-1)
    if not bool(done[-1]):
        raise ValueError("n-step transitions need whole episodes: the data ends mid-episode. Collect whole "
                         "episodes (frames_per_batch a multiple of the episode length) or use n_steps=1.")
    ends = (done.nonzero().squeeze(-1) + 1).tolist()
    multi_step = MultiStep(gamma=gamma, n_steps=n_steps)
    parts, start = [], 0
    for end in ends:
        episode = flat[start:end]
        out = multi_step(episode.unsqueeze(0)).squeeze(0)
        # MultiStep shifts the next observation but not the end flags: a window that reaches the episode's end
        # must carry the last step's terminated/done, or it would bootstrap from the terminal observation.
        last = torch.arange(end - start) + out["steps_to_next_obs"].reshape(-1) - 1
        for key in ("done", "terminated", "truncated"):
            if ("next", key) in episode.keys(True):
                out["next", key] = episode["next", key][last]
        parts.append(out)
        start = end
    return torch.cat(parts, 0)


def demo_transitions(path: str | Path, keys: list, *, pixels: bool, num_demos: int | None = None,
                     terminal_at_end: bool = True, n_steps: int = 1, gamma: float = 0.99,
                     action_spec=None, reward_mode: str = "episode_end",
                     time_feature_steps: int | None = None) -> TensorDictBase:
    """Demo transitions from a LeRobot dataset (``d2r collect``), with their GT sparse rewards (n-step ones
    with ``n_steps > 1``, see :func:`to_training_data`); with ``reward_mode="per_step"`` the reward is the GT
    success flag at every step (``next.success``), matching a per-step reward source's timing.

    With ``action_spec`` (the env's), demo actions outside its bounds are refused: a learner that acts in
    the action space must not train its critic or BC policy on actions it can never take.

    With ``time_feature_steps`` (the env's ``max_steps``) the observations get the
    :class:`~torchrl_d2r.transforms.TimeFeature` the env appends (``env.time_feature`` in the recipes).
    """
    if reward_mode not in REWARD_TIMINGS:
        raise ValueError(f"demo_transitions: reward_mode must be one of {REWARD_TIMINGS}, got {reward_mode!r}.")
    side = read_sidecar(path)
    cam = side.get("critic_camera", "corner2")
    episodes = None if num_demos is None else list(range(num_demos))
    policy_cam = None
    if pixels:
        policy_cam = next((k for k in _image_features(path) if k.startswith(cam + "_")), None)
        if policy_cam is None:
            raise ValueError(f"{path}: no policy view recorded (features: {_image_features(path)}); "
                             "collect with `d2r collect --policy-pixels`.")
    data = read_demo_transitions(path, policy_camera=policy_cam, episodes=episodes, progress=True)
    if action_spec is not None:
        check_demo_actions(data["action"], action_spec, path)
    if time_feature_steps:
        TimeFeature(time_feature_steps)(data)
    if reward_mode == "per_step":
        data["next", "reward"] = data["next", "success"].to(data["next", "reward"].dtype).reshape(
            data["next", "reward"].shape)
    return to_training_data(data, keys, terminal_at_end=terminal_at_end, n_steps=n_steps, gamma=gamma)


def check_demo_actions(actions: torch.Tensor, action_spec, path="the demos") -> None:
    """Raises ``ValueError`` naming the worst offender when demo actions leave ``action_spec``'s bounds."""
    low, high = action_spec.space.low.to(actions), action_spec.space.high.to(actions)
    excess = torch.maximum(low - actions, actions - high).clamp_min(0)
    if (excess > 1e-5).any():
        row, dim = divmod(int(excess.argmax()), actions.shape[-1])
        raise ValueError(
            f"{path}: {int((excess > 1e-5).any(-1).sum())} of {actions.shape[0]} demo actions lie outside the "
            f"action space [{low.min().item():g}, {high.max().item():g}] (e.g. row {row}, dim {dim}: "
            f"{actions[row, dim].item():.3f}). The simulator clips them, so they are not the actions it executed; "
            "datasets from `d2r collect` before 2026-12-12 stored the scripted policy's raw output: collect "
            "them again (`d2r collect --overwrite ...`), or clip the actions to the action space.")


def _image_features(path) -> list[str]:
    feats = dataset_features(path)
    return [k[len(IMAGE_PREFIX):] for k in feats if k.startswith(IMAGE_PREFIX)]
