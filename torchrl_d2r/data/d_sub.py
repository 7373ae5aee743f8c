"""D_sub from a LeRobot demo dataset: which episodes, which camera, which split, which task text.

:func:`load_d_sub` is what ``d2r optimize`` and ``d2r evaluate`` run on ``--demos``. Its keyword arguments are
those commands' D_sub flags (``num_demos`` is ``--num-demos``, ...). Its errors and notes name the arguments
as Python has them (``num_demos=5``, `` `first_demo` ``), as the rest of the library does; the CLI shows them as its
flags (``--num-demos 5``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_d2r.data.demos import read_demo_episodes, resolve_camera, success_rule_description
from torchrl_d2r.data.episode_lists import EpisodeSplit, parse_episodes
from torchrl_d2r.data.lerobot_io import check_demos_source, open_lerobot_dataset, read_sidecar
from torchrl_d2r.data.prefix_clips import LabelAlignment, PrefixClipDataset

__all__ = ["DSubSelection", "load_d_sub"]


@dataclass
class DSubSelection(EpisodeSplit):
    """What :func:`load_d_sub` chose and built.

    Attributes:
        d_sub: the prefix-clip dataset (optimization demos first, then the held-out ones).
        task: the task in words, for the generic instruction (no final period).
        camera: the image feature the clips are cut from (short name).
        episodes: the dataset episodes used, in order (the first ``num_demos`` optimize).
        num_demos: optimization demos.
        num_test: held-out demos.
        dataset_task: the task id the dataset was recorded for (its ``d2r.json``), ``None`` for datasets made
            elsewhere.
        summary: one line on what was read (camera, episodes, lengths, label rule).
        notes: the defaults that had to shrink to fit the dataset, in words (for the user to see).
    """

    d_sub: PrefixClipDataset
    task: str
    camera: str
    episodes: list[int]
    num_demos: int
    num_test: int
    dataset_task: str | None = None
    summary: str = ""
    notes: list[str] = field(default_factory=list)



def load_d_sub(
    demos: str | Path,
    *,
    camera: str | None = None,
    episodes: str | Sequence[int] | None = None,
    first_demo: int | None = None,
    num_demos: int | None = None,
    num_test: int | None = None,
    task_description: str | None = None,
    success_key: str = "next.success",
    success_last_k: int | None = None,
    success_reward_above: float | None = None,
    frame_size: int = 224,
    frame_stride: int = 1,
    success_once_is_enough: bool = True,
    alignment: LabelAlignment = "frame",
    progress: bool = True,
) -> DSubSelection:
    """D_sub and the task text from a demo dataset: ours (its ``d2r.json`` gives the defaults) or any LeRobot v3
    dataset (camera, labels and episodes from the arguments).

    Args:
        demos: the dataset (folder or hub repo id).

    Keyword Args:
        camera: the image feature the critic reads (full or short name; default: ``d2r.json``'s, or the
            dataset's only one).
        episodes: the episodes to use, in order (``"0-9"``, ``"0,2,5"`` or a list); default: every episode from
            ``first_demo`` on. Not with ``first_demo``.
        first_demo: the first optimization episode when ``episodes`` is not given (default 0).
        num_demos: optimization demos (default 3, or every episode of a smaller selection).
        num_test: held-out demos after them (default: the task's official split, 5 for datasets made elsewhere;
            fewer if the selection has fewer).
        task_description: the task in words (default: ``d2r.json``'s instruction, else the dataset's task).
        success_key, success_last_k, success_reward_above: the label rule
            (:func:`~torchrl_d2r.data.read_demo_episodes`).
        frame_size: decoded frames are resized to this square size.
        frame_stride: keep every N-th recorded frame.
        success_once_is_enough: sticky labels (:class:`~torchrl_d2r.data.PrefixClipDataset`).
        alignment: ``"frame"`` or ``"official"`` label alignment.
        progress: a progress bar over the decoded episodes.

    Raises:
        FileNotFoundError, ValueError: a missing or damaged dataset, a selection or split that does not fit it,
            or no task text; the message says which argument to change.

    Examples:
        >>> sel = load_d_sub("outputs/demos/box-close", num_demos=3, num_test=2)  # doctest: +SKIP
        >>> sel.d_sub.split("test"), sel.task, sel.notes  # doctest: +SKIP
    """
    try:  # a missing, empty or damaged folder is named before anything else
        check_demos_source(demos)
    except (FileNotFoundError, ValueError) as err:
        raise type(err)(f"demos={err}") from None
    side = read_sidecar(demos) if Path(demos).exists() else {}
    camera = resolve_camera(demos, camera or side.get("critic_camera"))
    total = open_lerobot_dataset(demos).meta.total_episodes
    shown = episodes if isinstance(episodes, str) or episodes is None else ",".join(map(str, episodes))
    first = first_demo
    notes = []
    if episodes and first is not None:
        raise ValueError(f"first_demo={first} and episodes={shown} both choose the episodes; pass one "
                         f"(e.g. episodes={first}-{total - 1} instead of first_demo={first}).")
    if episodes:
        pool = parse_episodes(episodes) if isinstance(episodes, str) else [int(e) for e in episodes]
        what = f"the selection episodes={shown}"
    else:  # every episode from first_demo on, in dataset order
        first = first or 0
        pool = list(range(first, total))
        what = f"the dataset {demos}" + (f" from first_demo={first}" if first else "")
        if not pool:
            raise ValueError(f"{demos} has {total} demos: first_demo={first} leaves 0. Lower `first_demo` "
                             f"(at most {total - 1}).")
    n = len(pool)
    if num_demos is None:  # the official 3, or every episode there is
        num_demos = min(3, n)
        if num_demos < 3:
            notes.append(f"NOTE: {what} has {n} episode(s): all are optimization demos (num_demos={num_demos}; "
                         "the default is 3).")
    elif not 1 <= num_demos <= n:
        raise ValueError(f"num_demos={num_demos}: {what} has {n} episode(s); pass `num_demos` between 1 and {n}"
                         + (" or lower `first_demo`." if first else "."))
    rest = n - num_demos
    if num_test is None:  # the task's official held-out split; 5 (MetaWorld's and the real robot's) otherwise
        # the envs layer imports torchrl.envs (0.6 s): only a default held-out split asks for the task table
        from torchrl_d2r.envs.tasks import get_task_info

        default = get_task_info(side["task"]).num_test_demos if "task" in side else 5
        num_test = min(default, rest)
        if num_test < default:
            notes.append(f"NOTE: held-out test split of {num_test} demo(s) (num_test={num_test}; the default is "
                         f"{default}): {what} has {rest} episode(s) after the {num_demos} optimization demos.")
    elif not 0 <= num_test <= rest:
        raise ValueError(f"num_test={num_test}: {what} has {n} episode(s), {rest} after the {num_demos} "
                         f"optimization demos (`num_demos`); pass num_test={rest} or fewer.")
    labels = dict(success_key=success_key, success_last_k=success_last_k,
                  success_reward_above=success_reward_above)
    read = read_demo_episodes(demos, cameras=[camera], episodes=pool[:num_demos + num_test], frame_size=frame_size,
                              frame_stride=frame_stride, progress=progress, **labels)
    d_sub = PrefixClipDataset(read, camera=camera, num_demos=num_demos, num_test=num_test,
                              success_once_is_enough=success_once_is_enough, alignment=alignment)
    summary = (f"demos: camera {camera!r}, episodes {[d.episode_index for d in read]} (lengths "
               f"{[len(d) for d in read]}), labels from {success_rule_description(**labels)}, {alignment} alignment"
               + (f", every {frame_stride}-th frame" if frame_stride > 1 else ""))
    task = task_description or side.get("instruction") or read[0].task
    if not task:
        raise ValueError(f"{demos}: the dataset names no task; pass task_description=TEXT.")
    task = task.strip().rstrip(".")  # the generic instruction adds its own period
    return DSubSelection(d_sub=d_sub, task=task, camera=camera, episodes=[d.episode_index for d in read],
                         num_demos=num_demos, num_test=num_test, dataset_task=side.get("task"), summary=summary,
                         notes=notes)
