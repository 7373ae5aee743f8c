"""The task registry: simulator, scene name, defaults and the official language instructions."""
from __future__ import annotations

from dataclasses import dataclass

from torchrl_d2r.extras import is_missing

__all__ = [
    "TaskInfo",
    "METAWORLD_INSTRUCTIONS",
    "ROBOMIMIC_INSTRUCTIONS",
    "ROBOSUITE_TASKS",
    "get_task_info",
    "list_tasks",
]

# The official Demo2Reward code's task strings (datasets/metaworld.py): lower case, no period.
METAWORLD_INSTRUCTIONS: dict[str, str] = {
    "assembly": "pick up a nut and place it onto a peg",
    "box-close": "grasp the cover and close the box with it",
    "coffee-push": "push a mug under a coffee machine",
    "stick-pull": "grasp a stick and pull a box with the stick",
}

# The official code's RoboMimic descriptions (datasets/robomimic.py), taken from the robosuite
# paper. "suare" is the official code's typo; it is kept because it is what the paper's
# optimized prompts started from.
ROBOMIMIC_INSTRUCTIONS: dict[str, str] = {
    "square": (
        "Two colored pegs (one square and one round) are mounted on the tabletop, and a suare nut "
        "is placed on the table in front of a single robot arm. The robot must fit the square nut "
        "onto the square peg"
    ),
    "can": (
        "A can is placed in a bin in front of a single robot arm. There are four containers next "
        "to the bin. The robot must place the can into its corresponding container"
    ),
}

# Our task name -> robosuite environment class name.
ROBOSUITE_TASKS: dict[str, str] = {"can": "PickPlaceCan", "square": "NutAssemblySquare"}


@dataclass(frozen=True)
class TaskInfo:
    """Everything :func:`~torchrl_d2r.envs.make_env` needs to know about one task.

    Args:
        name: the full task name, e.g. ``"metaworld/box-close"``.
        suite: ``"metaworld"`` or ``"robosuite"``.
        scene: the simulator's own name (``"box-close-v3"``, ``"PickPlaceCan"``).
        instruction: the language instruction (the official code's task string).
        max_steps: default episode length in policy steps.
        action_repeat: simulator steps per policy step.
        critic_camera: the third-person camera the official code gives the critic.
        num_test_demos: default size of the held-out test split of the demos (official code).
    """

    name: str
    suite: str
    scene: str
    instruction: str
    max_steps: int
    action_repeat: int
    critic_camera: str
    num_test_demos: int


def _metaworld_scenes() -> list[str]:
    """Every MetaWorld v3 scene; without MetaWorld installed, the paper's tasks (whose names this module knows),
    so that a dataset of one of them is read and its clips scored by a core install."""
    try:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    except ModuleNotFoundError as err:
        if not is_missing(err, "metaworld"):
            raise
        return sorted(f"{name}-v3" for name in METAWORLD_INSTRUCTIONS)
    return sorted(ALL_V3_ENVIRONMENTS)


def list_tasks() -> list[str]:
    """All valid task names: every MetaWorld v3 task and the robosuite (RoboMimic) tasks."""
    mw = [f"metaworld/{s.removesuffix('-v3')}" for s in _metaworld_scenes()]
    return mw + [f"robosuite/{t}" for t in ROBOSUITE_TASKS]


def get_task_info(task: str) -> TaskInfo:
    """Looks a task up by name.

    Args:
        task: ``"metaworld/<name>"`` (any MetaWorld v3 task, with or without ``-v3``) or
            ``"robosuite/can"`` / ``"robosuite/square"``.

    Raises:
        ValueError: for an unknown task, listing the valid ones.

    Examples:
        >>> get_task_info("metaworld/box-close").scene
        'box-close-v3'
    """
    suite, sep, name = task.partition("/")
    if sep and suite == "metaworld":
        name = name.removesuffix("-v3")
        scene = f"{name}-v3"
        if scene in _metaworld_scenes():
            instruction = METAWORLD_INSTRUCTIONS.get(name, name.replace("-", " "))
            return TaskInfo(task, "metaworld", scene, instruction, 100, 2, "corner2", 5)
    elif sep and suite == "robosuite" and name in ROBOSUITE_TASKS:
        steps = {"can": 200, "square": 300}[name]
        n_test = {"can": 0, "square": 10}[name]
        return TaskInfo(
            task, "robosuite", ROBOSUITE_TASKS[name], ROBOMIMIC_INSTRUCTIONS[name], steps, 1, "agentview", n_test
        )
    raise ValueError(
        f"Unknown task {task!r}. Valid tasks are 'metaworld/<name>' for any MetaWorld v3 task or "
        f"'robosuite/can' / 'robosuite/square'. Valid names: {', '.join(list_tasks())}."
    )
