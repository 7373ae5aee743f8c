"""A ``d2r optimize`` run's D_sub split and decision settings (``RUN/data.json``): written once by the run, reused
by ``d2r evaluate --run``, shown by ``d2r report``.

:class:`RunData` is the file's one owner: :meth:`RunData.save` writes it (or checks that a resumed run matches
it), :meth:`RunData.load` reads it, and :meth:`RunData.settings_for` turns it into the settings an evaluation of
the run must use, refusing a given setting that differs. The optimizer's own files (``settings.json``,
``runs/*/steps.jsonl``, ``best.json``) belong to :class:`~torchrl_d2r.optim.Demo2RewardOptimizer`.

Examples:
    >>> import tempfile
    >>> data = RunData(demos="/data/box-close", camera="corner2", episodes=[0, 1, 2, 3], num_demos=3, num_test=1,
    ...                task_description="close the box",
    ...                settings={**dict.fromkeys(RUN_SETTINGS), "frame_size": 224, "threshold": 0.5})
    >>> data.optimize_episodes, data.test_episodes
    ([0, 1, 2], [3])
    >>> with tempfile.TemporaryDirectory() as run:
    ...     data.save(run)
    ...     RunData.load(run) == data
    True
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrl_d2r.data.demos import resolve_camera
from torchrl_d2r.data.episode_lists import EpisodeSplit, parse_episodes
from torchrl_d2r.run_files import DATA_JSON, RunFiles, read_json, write_json

__all__ = ["DATA_JSON", "RUN_SETTINGS", "RunData", "resolved_demos"]

#: The D_sub and decision settings kept as given (by the names of the library's parameters: ``alignment`` and
#: ``success_once_is_enough`` of :func:`~torchrl_d2r.data.load_d_sub`, ...); the split (episodes, counts), the camera
#: and the task text are kept resolved.
RUN_SETTINGS = ("alignment", "success_once_is_enough", "frame_size", "frame_stride", "success_key", "success_last_k",
                "success_reward_above", "threshold", "lam", "answer_rule", "min_answer_mass", "real_robot")
#: data.json keys of runs written before the settings were named by their parameters (the CLI's flags then):
#: old key -> (its setting, the setting's value from the old one).
_OLD_KEYS = {"label_alignment": ("alignment", lambda v: v),
             "raw_labels": ("success_once_is_enough", lambda v: None if v is None else not v)}


def _current(raw: Mapping[str, Any]) -> dict[str, Any]:
    """A data.json's contents with any old key read as its setting (:data:`_OLD_KEYS`), so a run written before
    the rename resumes and is reused as it was.

    Examples:
        >>> _current({"label_alignment": "official", "raw_labels": True, "frame_size": 224})
        {'frame_size': 224, 'alignment': 'official', 'success_once_is_enough': False}
    """
    out = dict(raw)
    for old, (name, value) in _OLD_KEYS.items():
        if old in out:
            old_value = out.pop(old)
            out.setdefault(name, value(old_value))
    return out


def resolved_demos(demos: str | Path) -> str:
    """A local dataset as its absolute path; a hub repo id as given."""
    path = Path(demos)
    return str(path.resolve()) if path.exists() else str(demos)


@dataclass(frozen=True)
class RunData(EpisodeSplit):
    """What a run was optimized on.

    Args:
        demos: the dataset (:func:`resolved_demos`).
        camera: the image feature the clips were cut from.
        episodes: the dataset episodes used, in order: the first ``num_demos`` optimize, the rest are held out.
        num_demos: optimization demos.
        num_test: held-out demos.
        task_description: the task in words.
        settings: the value of every :data:`RUN_SETTINGS` name.
    """

    demos: str
    camera: str
    episodes: list[int]
    num_demos: int
    num_test: int
    task_description: str
    settings: dict[str, Any] = field(default_factory=dict)


    @classmethod
    def from_selection(cls, demos: str | Path, selection, settings: Mapping[str, Any]) -> RunData:
        """From :func:`~torchrl_d2r.data.load_d_sub`'s selection and the settings given (every
        :data:`RUN_SETTINGS` name; others are ignored)."""
        return cls(demos=resolved_demos(demos), camera=selection.camera, episodes=list(selection.episodes),
                   num_demos=selection.num_demos, num_test=selection.num_test, task_description=selection.task,
                   settings={k: settings[k] for k in RUN_SETTINGS})

    # ---- the file ---------------------------------------------------------------------------------
    def as_json(self) -> dict[str, Any]:
        """The file's layout: one flat object (the split, then the settings)."""
        return {"demos": self.demos, "camera": self.camera, "episodes": self.episodes,
                "optimize_episodes": self.optimize_episodes, "test_episodes": self.test_episodes,
                "num_demos": self.num_demos, "num_test": self.num_test, "task_description": self.task_description,
                **self.settings}

    @classmethod
    def load(cls, run_dir: str | Path) -> RunData | None:
        """``run_dir``'s data.json, or ``None`` for a run written before runs recorded it."""
        path = RunFiles(run_dir).data
        if not path.is_file():
            return None
        raw = _current(read_json(path))
        return cls(demos=raw["demos"], camera=raw["camera"], episodes=raw["episodes"], num_demos=raw["num_demos"],
                   num_test=raw["num_test"], task_description=raw["task_description"],
                   settings={k: raw.get(k) for k in RUN_SETTINGS})

    def save(self, run_dir: str | Path, *, check_only: bool = False) -> None:
        """Writes ``run_dir``'s data.json; where one exists, checks that it is this one instead.

        Args:
            check_only: write nothing (a resumed run checks before any work, and writes once it ran).

        Raises:
            ValueError: the directory holds a run on other demos or settings (each difference named), or
                ``run_dir`` is a file.
        """
        if Path(run_dir).exists() and not Path(run_dir).is_dir():
            raise ValueError(f"the run directory {str(run_dir)!r} is a file, not a directory: give a new or an "
                             "existing run directory.")
        path = RunFiles(run_dir).data
        new = self.as_json()
        if path.is_file():
            old = _current(read_json(path))
            diff = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
            if diff:
                raise ValueError(f"{run_dir} holds a run on other demos or settings ({path}: "
                                 + ", ".join(f"{k} {old.get(k)!r}, now {new.get(k)!r}" for k in diff)
                                 + "); use a new run directory.")
        elif not check_only:
            write_json(path, new)

    # ---- reusing it -------------------------------------------------------------------------------
    def settings_for(self, given: Mapping[str, Any], defaults: Mapping[str, Any], *, source: str | Path) -> dict:
        """The D_sub and decision settings an evaluation of this run uses: the run's, where ``given`` (the
        command's, by parameter name) leaves a setting at its default or gives the run's own value.

        Args:
            given: ``demos``, ``episodes``, ``first_demo``, ``num_demos``, ``num_test``, ``camera``,
                ``task_description`` and every :data:`RUN_SETTINGS` name, as the command has them.
            defaults: the :data:`RUN_SETTINGS` defaults (a setting at its default counts as not given).
            source: the data.json named in errors.

        Returns:
            ``episodes`` (comma-separated), ``first_demo`` (``None``), ``num_demos``, ``num_test``, ``camera``,
            ``task_description`` and every :data:`RUN_SETTINGS` name, with the run's values.

        Raises:
            ValueError: a given setting with another value than the run's (named, with how to fix it).
        """
        fix = "or evaluate without `run`."

        def conflict(name: str, value, theirs) -> ValueError:
            if isinstance(value, bool) and isinstance(theirs, bool):  # a switch: both sides as settings (the
                theirs = f"{name}={theirs}"                              # CLI shows each as its switch)
            return ValueError(f"{name}={value} differs from the run's {theirs} ({source}): drop `{name}` to reuse "
                              f"the run's split and settings, {fix}")

        if resolved_demos(given["demos"]) != self.demos:
            raise ValueError(f"demos={given['demos']} is not the run's dataset {self.demos} ({source}): pass "
                             f"demos={self.demos}, {fix}")
        n, eps = self.num_demos + self.num_test, self.episodes
        for name in ("num_demos", "num_test"):
            if given[name] is not None and given[name] != getattr(self, name):
                raise conflict(name, given[name], getattr(self, name))
        if given["episodes"] and parse_episodes(given["episodes"])[:n] != eps:
            raise conflict("episodes", given["episodes"], ",".join(map(str, eps)))
        if given["first_demo"] is not None and list(range(given["first_demo"], given["first_demo"] + n)) != eps:
            raise conflict("first_demo", given["first_demo"], f"episodes {','.join(map(str, eps))}")
        if given["camera"] is not None and resolve_camera(given["demos"], given["camera"]) != self.camera:
            raise conflict("camera", given["camera"], self.camera)
        task = given["task_description"]
        if task is not None and task.strip().rstrip(".") != self.task_description:
            raise conflict("task_description", repr(task), repr(self.task_description))
        for name in RUN_SETTINGS:
            if given[name] != defaults[name] and given[name] != self.settings[name]:
                raise conflict(name, given[name],
                               "(not set)" if self.settings[name] is None else self.settings[name])
        return {"episodes": ",".join(map(str, eps)), "first_demo": None, "num_demos": self.num_demos,
                "num_test": self.num_test, "camera": self.camera, "task_description": self.task_description,
                **self.settings}

    def describe(self, source: str | Path) -> str:
        """One line on the split and the settings an evaluation takes from the run."""
        return (f"split and settings from the run ({source}): demos {self.demos}, camera {self.camera!r}, "
                f"optimization episodes {self.optimize_episodes}, test episodes {self.test_episodes}, "
                + ", ".join(f"{k}={v}" for k, v in self.settings.items() if v is not None))
