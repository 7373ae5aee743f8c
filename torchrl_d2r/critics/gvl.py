"""GVL (Ma et al. 2024) as the paper ran it: task-completion percentages of shuffled frames, in context of a
demonstration's frames with known completion."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar
import re
from collections.abc import Sequence

import numpy as np
import torch

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import as_clip, resize_frames, subsample_indices
from torchrl_d2r.critics.registry import RewardModelConfig, register_reward_model
from torchrl_d2r.vlm.base import Query, SamplingParams, VLMBackend

__all__ = ["GVLConfig", "GVLRewardModel", "GVL_SYSTEM_PROMPT", "parse_gvl_answer", "gvl_query"]

# Verbatim from the paper's supplementary ("GVL"); "{}%" is literal text of the format it asks for.
GVL_SYSTEM_PROMPT = (
    "You are an expert roboticist tasked with predicting task completion percentages.\n\n"
    "The task completion percentage must be between 0 and 100, where:\n"
    "- 0% corresponds to the initial state\n"
    "- 100% corresponds to full task completion\n\n"
    "Frames may be presented in random order. Do not assume any temporal ordering.\n"
    "Estimate completion based only on the visual state of each frame.\n\n"
    "For each frame, output strictly:\n"
    "\"Frame {i}: Task Completion Percentages:{}%\"\n"
    "Do not include any additional text."
)

_FRAME_RE = re.compile(r"Frame\s*\{?\s*(\d+)\s*\}?\s*:?\s*Task\s+Completion\s+Percentages?\s*:?\s*\{?\s*"
                       r"(-?\d+(?:\.\d+)?)\s*\}?\s*%", re.IGNORECASE)


def parse_gvl_answer(text: str | None, num_frames: int) -> dict[int, float]:
    """``{frame number (1-based): percentage}`` for every well-formed "Frame i: Task Completion Percentages: x%"
    line with 1 ≤ i ≤ ``num_frames`` (the first value per frame; percentages clipped to [0, 100]).

    Examples:
        >>> parse_gvl_answer("Frame 1: Task Completion Percentages: 20%\\nFrame 2: Task Completion Percentages:85%", 2)
        {1: 20.0, 2: 85.0}
    """
    out: dict[int, float] = {}
    for match in _FRAME_RE.finditer(text or ""):
        i, value = int(match.group(1)), float(match.group(2))
        if 1 <= i <= num_frames and i not in out:
            out[i] = min(100.0, max(0.0, value))
    return out


def gvl_query(task: str, demo_frames: Sequence[np.ndarray], demo_percent: Sequence[int], initial: np.ndarray,
              frames: Sequence[np.ndarray]) -> Query:
    """The paper's GVL user prompt: the (already shuffled) demo frames with their completion, the episode's
    initial frame, then the (already shuffled) policy frames."""
    content: list = [
        f"You are an expert roboticist tasked with predicting task completion percentages for a robot performing "
        f"the following task: {task}. The task completion percentages are between 0 and 100, where 100 "
        "corresponds to full task completion. \n\n"
        "We provide several examples of the robot performing the task at various stages and their corresponding "
        "task completion percentages. Note that these frames are in random order, so please pay attention to the "
        "individual frames when reasoning about task completion percentage.\n\n"
        "Example frames (with known completion):"
    ]
    for n, (img, pct) in enumerate(zip(demo_frames, demo_percent), 1):
        content += [f"Frame {n}: ", img, f"Task completion: {pct}%"]
    content += ["Now consider a new episode.\n\nInitial frame of this episode:", initial,
                "In the initial robot scene, the task completion percentage is 0.\n\n"
                f"Now, estimate task completion for the task: {task}. Output the task completion percentage for the "
                "following frames that are presented in random order. For each frame, format your response as "
                "follow: Frame {i}: Task Completion Percentages:{}%"]
    for n, img in enumerate(frames, 1):
        content += [f"Frame {n}:", img]
    return Query(GVL_SYSTEM_PROMPT, tuple(content))


class GVLRewardModel(RewardModel):
    """GVL's reward: the VLM estimates the completion percentage of each of the episode's ``num_frames``
    frames, shuffled, in context of ``num_demo_frames`` demo frames, also shuffled, labeled with their
    completion (frame j of T: round(100 j / (T - 1))); the reward is the episode's final frame's
    percentage / 100. Greedy decoding (the paper disables sampling), the answer without a description.

    Parsing is tolerant (see :func:`parse_gvl_answer`); an answer without the final frame's percentage is
    counted in ``backend.stats.malformed`` and returned unscored — never a silent 0. Shuffles are seeded per
    clip: ``seed`` and the clip's position in the model's call count.

    Deviation (noted): the paper's box writes the initial frame as a demo frame ⟨o^d_i⟩ under "Initial frame of
    this episode"; GVL shows the evaluated episode's own first frame there, which is what is sent here.

    Args:
        backend: the VLM.
        demo: a demonstration's frames, ``uint8 [T, H, W, 3]``.

    Keyword Args:
        instruction: the task description.
        num_demo_frames, num_frames: 10 and 5 in the paper.
        image_size: frames are resized to this square size.
        threshold: decision threshold on the reward (for confusion matrices).
        max_new_tokens: answer budget.
        seed: the shuffles' seed.
    """

    def __init__(self, backend: VLMBackend, demo: np.ndarray, *, instruction: str | None = None,
                 num_demo_frames: int = 10, num_frames: int = 5, image_size: int = 224, threshold: float = 0.5,
                 max_new_tokens: int = 128, seed: int = 0) -> None:
        demo = as_clip(demo, "GVLRewardModel", min_frames=2, what="the demo")
        self.backend = backend
        self.instruction = instruction
        self.num_frames = num_frames
        self.image_size = image_size
        self.threshold = threshold
        self.max_new_tokens = max_new_tokens
        self.seed = seed
        self.binary = False
        self.name = f"GVL ({backend.name})"
        idx = list(subsample_indices(len(demo), num_demo_frames))
        self.demo_frames = resize_frames(demo[idx], image_size)
        self.demo_percent = [round(100 * j / (len(demo) - 1)) for j in idx]
        self._calls = 0

    def queries(self, clips: Sequence[np.ndarray], instruction: str, *, subsample: bool = True):
        """The queries and, per clip, (the shuffled position (1-based) of its final frame, its frame count)."""
        out, finals = [], []
        for clip in clips:
            clip = as_clip(clip, "GVLRewardModel")
            rng = np.random.default_rng([self.seed, self._calls])
            self._calls += 1
            frames = clip[list(subsample_indices(len(clip), self.num_frames))] if subsample else clip
            frames = resize_frames(frames, self.image_size)
            demo_order, clip_order = rng.permutation(len(self.demo_frames)), rng.permutation(len(frames))
            query = gvl_query(instruction, [self.demo_frames[i] for i in demo_order],
                              [self.demo_percent[i] for i in demo_order], resize_frames(clip[:1], self.image_size)[0],
                              [frames[i] for i in clip_order])
            out.append(query)
            finals.append((int(np.flatnonzero(clip_order == len(frames) - 1)[0]) + 1, len(frames)))
        return out, finals

    def __call__(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                 subsample: bool = True) -> CriticOutput:
        instruction = self._instruction(instruction)
        queries, finals = self.queries(clips, instruction, subsample=subsample)
        texts = self.backend.generate(queries, SamplingParams(max_new_tokens=self.max_new_tokens, temperature=0.0))
        values = [parse_gvl_answer(text, n).get(final) for text, (final, n) in zip(texts, finals)]
        out = self._output(self._parsed_results(
            texts, values, p1=lambda percent: percent / 100.0,
            error=lambda i: f"no completion percentage for frame {finals[i][0]} in the answer"))
        out.reward = torch.nan_to_num(out.p_success, nan=0.0) * out.scored
        return out


@register_reward_model("gvl", description="GVL: completion percentages of shuffled frames in context of a demo; "
                       "reward = final frame's / 100")
@dataclass(kw_only=True)
class GVLConfig(RewardModelConfig):
    """:class:`GVLRewardModel`'s options; it reads the task description and one demo, on a VLM.

    Keyword Args:
        threshold: the decision threshold on the reward (default 0.5).
        seed: the shuffles' seed.
    """

    text: ClassVar[str] = "task"
    demos: ClassVar[str] = "one"
    needs_backend: ClassVar[bool] = True

    seed: int = 0

    def build(self, *, backend, instruction, demo=None, demos=None) -> GVLRewardModel:
        return GVLRewardModel(backend, self._need_demo(demo), instruction=instruction, seed=self.seed,
                              **self._kw())
