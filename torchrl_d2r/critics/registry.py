"""Reward models by name, for ``d2r evaluate --reward-model`` and the recipes."""
from __future__ import annotations

import numpy as np

from torchrl_d2r.critics.base import RewardModel
from torchrl_d2r.vlm.base import VLMBackend

__all__ = ["REWARD_MODELS", "make_reward_model"]

#: name -> what it is (the paper's baselines and ablations).
REWARD_MODELS = {
    "vlm-sd": "VLM-SD: 5 subsampled frames, binary answer from the logits (the paper's critic)",
    "vlm-sd-full-video": "VLM-SD ablation: every frame of the clip",
    "vlm-sd-final-frame": "VLM-SD ablation: the final frame only",
    "vlm-sd-descr": "VLM-SD ablation: a description and reasoning before the answer (Descr.)",
    "icl": "ICL VLM-SD: one demonstration (10 frames) in context, then the clip (5 frames)",
    "gvl": "GVL: completion percentages of shuffled frames in context of a demo; reward = final frame's / 100",
    "roboreward": "RoboReward: 1-5 progress score on the full video, normalized to [0, 1]",
    "roboreward-raw": "RoboReward, raw 1-5 reward",
    "roboreward-binary": "RoboReward, binarized (4 and 5 -> 1)",
    "roboclip": "RoboCLIP: S3D (HowTo100M) similarity of the episode to a demo video, percentile-normalized",
}


def make_reward_model(name: str, backend: VLMBackend | None, *, instruction: str | None = None,
                      demo: np.ndarray | None = None, real_robot: bool = False, threshold: float | None = None,
                      seed: int = 0, s3d_files: tuple[str, str] | None = None,
                      calibration_demos: list[np.ndarray] | None = None) -> RewardModel:
    """A reward model of :data:`REWARD_MODELS` on ``backend``.

    Args:
        name: its name.
        backend: the VLM (for ``roboreward*``: ``teetone/RoboReward-8B`` in process).

    Keyword Args:
        instruction: the instruction / task description (``"preset:NAME"``: one of the paper's,
            :func:`~torchrl_d2r.critics.presets.resolve_instruction`).
        demo: the in-context demonstration's frames (``icl``, ``gvl``; RoboCLIP's target video).
        real_robot: the VLM-SD prompts' robot wording.
        threshold: the decision threshold (default: the model's own).
        seed: GVL's shuffles.
        s3d_files: RoboCLIP's ``(s3d_howto100m.pth, s3d_dict.npy)`` local paths.
        calibration_demos: RoboCLIP's normalization demos (default: ``[demo]``).
    """
    from torchrl_d2r.critics.gvl import GVLRewardModel
    from torchrl_d2r.critics.icl import ICLSuccessDetector
    from torchrl_d2r.critics.presets import resolve_instruction
    from torchrl_d2r.critics.roboreward import RoboRewardModel
    from torchrl_d2r.critics.success_detector import VLMSuccessDetector

    if name not in REWARD_MODELS:
        raise ValueError(f"unknown reward model {name!r}; use one of {sorted(REWARD_MODELS)}.")
    kw = {} if threshold is None else {"threshold": threshold}
    instruction = resolve_instruction(instruction)
    if name.startswith("vlm-sd"):
        frames = {"vlm-sd": 5, "vlm-sd-full-video": None, "vlm-sd-final-frame": 1, "vlm-sd-descr": 5}[name]
        return VLMSuccessDetector(backend, instruction=instruction, real_robot=real_robot, num_frames=frames,
                                  reasoning=name == "vlm-sd-descr", **kw)
    if name in ("icl", "gvl"):
        if demo is None:
            raise ValueError(f"the {name} reward model needs a demonstration (demo=frames of one demo).")
        if name == "icl":
            return ICLSuccessDetector(backend, demo, instruction=instruction, real_robot=real_robot, **kw)
        return GVLRewardModel(backend, demo, instruction=instruction, seed=seed, **kw)
    if name.startswith("roboreward"):
        mode = {"roboreward": "normalized", "roboreward-raw": "raw", "roboreward-binary": "binary"}[name]
        return RoboRewardModel(backend, instruction=instruction, mode=mode, **kw)
    from torchrl_d2r.critics.roboclip import RoboCLIPRewardModel

    if s3d_files is None or demo is None:
        raise ValueError("the roboclip reward model needs s3d_files=(s3d_howto100m.pth, s3d_dict.npy) and a demo "
                         "(its target video); see docs/baselines/roboclip.md.")
    model = RoboCLIPRewardModel.from_files(*s3d_files, target_video=demo, **kw)
    model.calibrate(calibration_demos or [demo])
    return model
