"""The meta-critic's prompts, in the official Demo2Reward code's wording (``utils/prompts.py``,
``utils/critic.py::refine_prompt``), and the parsing of its answer."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchrl_d2r.critics.prompts import robot_description
from torchrl_d2r.optim.objective import Confusion
from torchrl_d2r.vlm.base import Content, Query

__all__ = ["META_CRITIC_SYSTEM_TEMPLATE", "meta_critic_system_prompt", "FailureCase", "build_meta_query",
           "parse_meta_answer", "MetaAnswer"]

META_CRITIC_SYSTEM_TEMPLATE = (
    "You are the Meta-Critic, an expert at writing precise, unambiguous text instructions "
    "for another vision-language model (\"the Critic\") that must decide whether {robot_desc} "
    "has completed a task in a given video.\n"
    "\n"
    "The Critic receives:\n"
    "* A short sequence of RGB frames (a sparsely sampled video) from a single episode, "
    "ordered in time from the start to the current state (roughly 5-10 frames, every Nth frame).\n"
    "* Your instruction text.\n"
    "\n"
    "The Critic outputs task completion score as a single, binary character: \"1\" if the task "
    "is completed in the last frame; \"0\" otherwise. Different formatting is not allowed.\n"
    "\n"
    "Your goal is to rewrite the Critic's instruction so that its decisions align with the "
    "binary ground-truth labels of success/no success.\n"
    "\n"
    "Follow these principles at all times:\n"
    "\n"
    "* Define success strictly by clear visual evidence in the frames of the sequence.\n"
    "* Assume the video is sparsely sampled: avoid criteria that depend on seeing every "
    "moment of motion or exact trajectories.\n"
    "* State the task goal succinctly, then specify a minimal checklist of visual cues "
    "required for success.\n"
    "* Include explicit failure/ambiguity rules.\n"
    "* Specify what to ignore.\n"
    "* When needed, explicitly say how to compare frames.\n"
    "* Use imperative voice, and refer to objects as they appear visually.\n"
    "* Format your response exactly as follows without other additions or changes in formatting:\n"
    "Reasoning: <3-5 sentences about the ambiguities or mistakes of the current prompt that "
    "explain the failure cases.>\n"
    "Final Instruction: <updated and final instruction text>"
)

_REFINE_INTRO = (
    "Rewrite the instruction that will be given to a separate AI model (the Critic). "
    "The Critic receives a short sequence of RGB frames from a single episode and must "
    "decide whether {robot_desc} has completed the task in the final frame of that sequence. "
    "Your goal is to modify the instruction so that the Critic's binary decisions "
    "(1 = success, 0 = not successful) match the ground-truth labels as closely as "
    "possible. \n\n"
    "As a reference, you are given a demonstration of a successful task execution: "
    "a sequence of frames from a single episode, each followed by a binary ground-truth "
    "label indicating whether the task is already completed in that particular frame. "
    "Use this reference, together with the performance summary and failure cases, "
    "to refine the instruction."
)


def meta_critic_system_prompt(real_robot: bool = False) -> str:
    """The meta-critic's system prompt."""
    return META_CRITIC_SYSTEM_TEMPLATE.format(robot_desc=robot_description(real_robot))


@dataclass(frozen=True)
class FailureCase:
    """A clip the critic got wrong, shown to the meta-critic.

    Args:
        frames: the clip, ``uint8 [k, H, W, 3]``.
        output: what the critic answered.
        label: the ground truth.
    """

    frames: np.ndarray
    output: str
    label: bool


def build_meta_query(
    *,
    instruction: str,
    confusion: Confusion,
    reference_frames: np.ndarray,
    reference_labels: Sequence[bool],
    failures: Sequence[FailureCase],
    real_robot: bool = False,
) -> Query:
    """The meta-critic's step prompt.

    The performance summary prints each rate beside its own name. (The paper's typeset prompt shows
    "False Positive Rate: <TPR(p)>"; the official code prints the false positive and false negative rates
    there, which is what is meant.)

    Args:
        instruction: the current best instruction.
        confusion: its confusion matrix on the optimization set.
        reference_frames: the demonstration's frames already subsampled (every 3rd from an offset).
        reference_labels: their ground-truth labels.
        failures: up to 5 clips the critic got wrong, shuffled.
    """
    desc = robot_description(real_robot)
    content: list[Content] = [
        _REFINE_INTRO.format(robot_desc=desc),
        "Ground-truth reference demonstration (each is an image followed by its ground-truth labels):",
    ]
    for frame, label in zip(reference_frames, reference_labels):
        content += [frame, str(int(bool(label)))]
    content.append(f"Current Critic instruction:\n{instruction}")
    content.append("Performance summary of the current Critic instruction over evaluation episodes:\n"
                   + confusion.summary())
    if failures:
        content.append("Here are exemplar videos which the Critic judged incorrectly:")
        for case in failures:
            content += [*case.frames, f"Incorrect Critic output: {case.output}"]
    content.append("First provide the reasoning (3-5 sentences), then provide the instruction - both exactly as "
                   "required by the output format.")
    return Query(meta_critic_system_prompt(real_robot), tuple(content))


@dataclass(frozen=True)
class MetaAnswer:
    """The meta-critic's parsed reply.

    Args:
        instruction: the proposed instruction (``""`` if nothing usable).
        reasoning: the text after "Reasoning:" (``""`` if absent).
        parsed: whether the reply had the "Final Instruction:" section.
    """

    instruction: str
    reasoning: str
    parsed: bool


def parse_meta_answer(text: str) -> MetaAnswer:
    """The official rule: the instruction is the text after the last "Final Instruction:"; without it the
    first non-empty line (and the reply counts as not parsed).

    Examples:
        >>> parse_meta_answer("Reasoning: too loose.\\nFinal Instruction: Check the lid.").instruction
        'Check the lid.'
    """
    s = text.strip()
    marker = "Final Instruction:"
    idx = s.rfind(marker)
    reasoning = ""
    r = s.find("Reasoning:")
    if r != -1:
        end = idx if idx > r else len(s)
        reasoning = s[r + len("Reasoning:"):end].strip()
    if idx == -1:
        first = next((ln for ln in s.splitlines() if ln.strip()), "")
        return MetaAnswer(first.strip(), reasoning, False)
    return MetaAnswer(s[idx + len(marker):].strip(), reasoning, True)
