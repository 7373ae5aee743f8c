"""ICL VLM-SD: the success detector with one demonstration in context (the paper's ICL ablation)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar
from collections.abc import Sequence

import numpy as np

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import as_clip, resize_frames, subsample_indices
from torchrl_d2r.critics.prompts import robot_description
from torchrl_d2r.critics.registry import RewardModelConfig, register_reward_model
from torchrl_d2r.vlm.base import INSTRUCTION_SLOT, Query, VLMBackend

__all__ = ["ICLConfig", "ICLSuccessDetector", "ICL_SYSTEM_TEMPLATE", "ICL_INTRO", "ICL_TASK_TEMPLATE"]

# Verbatim from the paper's supplementary ("ICL VLM-SD"), line breaks as typeset.
ICL_SYSTEM_TEMPLATE = (
    "You are an expert roboticist tasked to decide whether {robot_desc} has completed a given task using two "
    "short videos and a task instruction.\n\n"
    "The first video shows a demonstration of successful task completion.\n\n"
    "The second video shows a robot policy attempting the task.\n\n"
    "Output format:\n\n"
    "Return a single character with no extra text:\n\n"
    "\"1\" if the task is completed in the second video;\n\n"
    "\"0\" otherwise.\n\n"
    "Do not explain your answer."
)
ICL_INTRO = (
    "Here are two short videos related to a robot task.\n\n"
    "The FIRST video is a demonstration of a robot successfully completing the task.\n\n"
    "The SECOND video shows a robot policy attempting the same task."
)
ICL_TASK_TEMPLATE = (
    "Task description: {instruction}.\n\n"
    "Using the demonstration video as a reference for what constitutes success, determine whether the robot in "
    "the SECOND video successfully completes the task.\n\n"
    "Output EXACTLY a single character, either 0 or 1, to denote task completion. Use 1 if the task is "
    "completed; 0 otherwise. Use no other symbols or formatting."
)


class ICLSuccessDetector(RewardModel):
    """VLM-SD with an in-context demonstration: the demo (``num_demo_frames`` frames, uniformly subsampled,
    the last kept) and then the policy clip (``num_frames``), the paper's ICL system and user prompts, and the
    binary answer read from the logits as in VLM-SD (P("1") over "0"/"1").

    The demonstration's frames come first, so the prefix shared across instructions (and across clips up to
    the policy frames) is long; the instruction is the task description.

    Args:
        backend: the VLM.
        demo: the in-context demonstration, ``uint8 [T, H, W, 3]`` (the paper samples one at random from the
            demos; pass e.g. ``demos[rng.integers(len(demos))].images[camera]``).

    Keyword Args:
        instruction: the task description (e.g. the MetaWorld task string).
        num_demo_frames: demo frames shown (10 in the paper).
        num_frames: policy frames (5).
        image_size: frames are resized to this square size.
        threshold: decision threshold on P("1").
        real_robot: "a robot" instead of "a simulated robot".
    """

    def __init__(self, backend: VLMBackend, demo: np.ndarray, *, instruction: str | None = None,
                 num_demo_frames: int = 10, num_frames: int = 5, image_size: int = 224, threshold: float = 0.5,
                 real_robot: bool = False) -> None:
        demo = as_clip(demo, "ICLSuccessDetector", what="the demo")
        self.backend = backend
        self.instruction = instruction
        self.num_frames = num_frames
        self.image_size = image_size
        self.threshold = threshold
        self.binary = True
        self.name = f"ICL VLM-SD ({backend.name})"
        self.system_prompt = ICL_SYSTEM_TEMPLATE.format(robot_desc=robot_description(real_robot))
        self.demo_frames = resize_frames(demo[list(subsample_indices(len(demo), num_demo_frames))], image_size)

    def clip_query(self, clip: np.ndarray, instruction: str = INSTRUCTION_SLOT, *, subsample: bool = True) -> Query:
        clip = as_clip(clip, type(self).__name__)
        if subsample:
            clip = clip[list(subsample_indices(len(clip), self.num_frames))]
        frames = resize_frames(clip, self.image_size)
        return Query(self.system_prompt, (ICL_INTRO, *self.demo_frames, *frames,
                                          ICL_TASK_TEMPLATE.format(instruction=instruction)))

    def __call__(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                 subsample: bool = True) -> CriticOutput:
        instruction = self._instruction(instruction)
        queries = [self.clip_query(c, INSTRUCTION_SLOT, subsample=subsample) for c in clips]
        return self._output(self.backend.score_clips(queries, instruction))


@register_reward_model("icl", description="ICL VLM-SD: one demonstration (10 frames) in context, then the clip "
                       "(5 frames)")
@dataclass(kw_only=True)
class ICLConfig(RewardModelConfig):
    """:class:`ICLSuccessDetector`'s options; it reads the task description and one demo, on a VLM.

    Keyword Args:
        threshold: the decision threshold on P("1") (default 0.5).
        real_robot: the prompts' robot wording.
    """

    text: ClassVar[str] = "task"
    demos: ClassVar[str] = "one"
    needs_backend: ClassVar[bool] = True

    real_robot: bool = False

    def build(self, *, backend, instruction, demo=None, demos=None) -> ICLSuccessDetector:
        return ICLSuccessDetector(backend, self._need_demo(demo), instruction=instruction,
                                  real_robot=self.real_robot, **self._kw())
