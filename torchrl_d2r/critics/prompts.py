"""The VLM-SD critic's prompts, verbatim from the official Demo2Reward code (``utils/prompts.py``).

The paper's typeset boxes differ in line breaks from the code's strings; the code's wording produced
the paper's numbers, so it is used here. The only variable part besides the instruction is the robot
description: "a simulated robot" in simulation, "a robot" on a real robot (the paper drops the word
"simulated" there).
"""
from __future__ import annotations

__all__ = [
    "CRITIC_SYSTEM_TEMPLATE",
    "CRITIC_USER_TEMPLATE",
    "critic_system_prompt",
    "critic_user_prompt",
    "generic_instruction",
    "parse_final_binary",
    "robot_description",
]

CRITIC_SYSTEM_TEMPLATE = (
    "You are an expert roboticist tasked to decide whether {robot_desc} has completed a "
    "given task using a short video and a task instruction.\n"
    "\n"
    "Output format:\n"
    "Return a single character with no extra text:\n"
    "\"1\" if the task is completed in this frame;\n"
    "\"0\" otherwise.\n"
    "Do not explain your answer."
)

# The episode prompt. In the message the clip's frames come first, then this text: every candidate
# instruction shares the images and the text before "{instruction}".
CRITIC_USER_TEMPLATE = (
    "Here is a sequence of frames showing a robot policy attempting to solve a task. "
    "I need your help determining whether the policy is successful.\n\n"
    "Instruction: {instruction}\n"
    "Output EXACTLY a single character, either 0 or 1, to denote task completion. "
    "Use 1 if the task is completed; 0 otherwise. Use no other symbols or formatting."
)


def robot_description(real_robot: bool) -> str:
    """ "a simulated robot", or "a robot" for a real one."""
    return "a robot" if real_robot else "a simulated robot"


# The Descr. ablation (the paper gives no wording for it): the answer line of the system prompt and the last
# sentence of the episode prompt ask for a description and reasoning first, then the same single character
# on the last line — WorldGym's "Explain your reasoning, and then output ..." scheme, which VLM-SD removed.
REASONING_SYSTEM_ANSWER = (
    "Output format:\n"
    "First describe what the robot does in the frames and explain your reasoning in a few sentences.\n"
    "Then, on the last line, return a single character:\n"
    "\"1\" if the task is completed in the final frame;\n"
    "\"0\" otherwise."
)
REASONING_USER_SUFFIX = (
    "First describe what happens in the frames and explain your reasoning. Then output, on the last line, "
    "EXACTLY a single character, either 0 or 1, to denote task completion. Use 1 if the task is completed; "
    "0 otherwise."
)


def critic_system_prompt(real_robot: bool = False, *, reasoning: bool = False) -> str:
    """The VLM-SD system prompt (``reasoning``: the Descr. ablation's)."""
    text = CRITIC_SYSTEM_TEMPLATE.format(robot_desc=robot_description(real_robot))
    if reasoning:
        text = text[:text.index("Output format:")] + REASONING_SYSTEM_ANSWER
    return text


def critic_user_prompt(instruction: str, *, reasoning: bool = False) -> str:
    """The VLM-SD episode prompt around ``instruction`` (the text after the frames)."""
    text = CRITIC_USER_TEMPLATE.format(instruction=instruction)
    if reasoning:
        text = text[:text.index("Output EXACTLY")] + REASONING_USER_SUFFIX
    return text


def parse_final_binary(text: str | None) -> int | None:
    r"""The final answer of a reasoning reply: the last "0" or "1" standing alone on the last non-empty line
    (optionally after "Answer:"), or ``None``.

    Examples:
        >>> parse_final_binary("The lid is on the box.\nAnswer: 1")
        1
        >>> parse_final_binary("I am not sure.") is None
        True
    """
    import re

    lines = [line.strip() for line in (text or "").splitlines() if line.strip()]
    if not lines:
        return None
    match = re.fullmatch(r"(?:\**\s*(?:final\s+)?answer\s*:?\s*\**\s*)?[\"'`*]*([01])[\"'`*.]*", lines[-1],
                         flags=re.IGNORECASE)
    return int(match.group(1)) if match else None


def generic_instruction(task: str, real_robot: bool = False) -> str:
    """Demo2Reward's initial instruction ℓ for a task string.

    Examples:
        >>> generic_instruction("close the box")
        'Evaluate the behavior of this simulated robot. The robot was instructed with the task: close the box.'
    """
    noun = "this robot" if real_robot else "this simulated robot"
    return f"Evaluate the behavior of {noun}. The robot was instructed with the task: {task}."
