"""An RL recipe run's folder: the one place that names its files (the optimize run's are
:mod:`torchrl_d2r.run_files`'s).

::

    <run>/summary.json      the reward-hacking monitor's rates and the last GT evaluation (the recipes write it)
    <run>/episodes.jsonl    one line per training episode: its frames, reward and GT success
    <run>/report.html       ``d2r report``'s page (:mod:`torchrl_d2r.rl.report`)

The recipes (``recipes/``), the report and the experiment scripts take these names from :class:`RLRunFiles`; a
test holds them to it. It imports nothing, so reading a run's files loads no simulator or model.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["EPISODES_JSONL", "SUMMARY_JSON", "RLRunFiles"]

SUMMARY_JSON = "summary.json"
EPISODES_JSONL = "episodes.jsonl"
_REPORT = "report.html"


class RLRunFiles:
    """The paths of one RL run folder (nothing is created or read).

    Args:
        root: the run folder (``<logger.log_dir>/<run name>``).

    Examples:
        >>> files = RLRunFiles("outputs/logs/ibrl_drawer-open")
        >>> files.summary.as_posix(), files.is_run()
        ('outputs/logs/ibrl_drawer-open/summary.json', False)
    """

    __slots__ = ("root",)

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RLRunFiles({str(self.root)!r})"

    summary = property(lambda self: self.root / SUMMARY_JSON, doc="the monitor's rates and the last evaluation")
    episodes = property(lambda self: self.root / EPISODES_JSONL, doc="the training episodes' log")
    report = property(lambda self: self.root / _REPORT, doc="``d2r report``'s page")

    def is_run(self) -> bool:
        """Whether the folder holds a finished recipe run (its summary and its episode log)."""
        return self.summary.is_file() and self.episodes.is_file()
