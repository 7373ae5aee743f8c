"""A ``d2r optimize`` run directory's files: the one place that names them and reads and writes its JSON files.

::

    RUN_DIR/settings.json            the optimizer's settings (a resume must match)
    RUN_DIR/data.json                the D_sub split and decision settings (torchrl_d2r.optim.run_data)
    RUN_DIR/runs/<run>/steps.jsonl   one line per refinement step of one (meta-critic, restart) run
    RUN_DIR/best.json                the result (torchrl_d2r.critics.best_json reads it)
    RUN_DIR/score_cache.sqlite       every score, so a resume or an evaluation scores nothing twice
    RUN_DIR/clip_scores.json         every clip's P("1") under the initial and the best instruction
    RUN_DIR/frames/                  the frames the report shows
    RUN_DIR/plots/                   the run's figures
    RUN_DIR/evaluations.jsonl        one line per ``d2r evaluate --run``
    RUN_DIR/warnings.txt             the warnings the run gave
    RUN_DIR/report.html              ``d2r report``'s page
    RUN_DIR/.lock                    held by the process writing the directory (torchrl_d2r.optim.run_lock)

Every other module takes these names from :class:`RunFiles` (a test holds the package to it). It imports
nothing of the package, so every layer that needs a run's files may import it.

A JSONL log (``steps.jsonl``, ``evaluations.jsonl``) is appended one line at a time, so a process killed while
writing leaves at most its last line cut. :func:`read_jsonl` is the one policy for that: a cut **last** line is
skipped with a warning (a resuming writer, ``repair=True``, also drops it from the file before appending); an
unreadable line anywhere else is an error, since no kill leaves one there.
"""
from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["BEST_JSON", "CLIP_SCORES", "DATA_JSON", "SETTINGS_JSON", "RunFiles", "append_jsonl", "json_line",
           "page_assets", "read_json", "read_jsonl", "tee_warnings", "write_json"]

SETTINGS_JSON = "settings.json"
DATA_JSON = "data.json"
BEST_JSON = "best.json"
CLIP_SCORES = "clip_scores.json"
_RUNS = "runs"
_STEPS = "steps.jsonl"
_SCORE_CACHE = "score_cache.sqlite"
_FRAMES = "frames"
_PLOTS = "plots"
_EVALUATIONS = "evaluations.jsonl"
_WARNINGS = "warnings.txt"
_REPORT = "report.html"
_LOCK = ".lock"
_PAGE_ASSETS = "_files"


class RunFiles:
    """The paths of one optimize run directory (nothing is created or read).

    Args:
        root: the run directory.

    Examples:
        >>> files = RunFiles("outputs/runs/box")
        >>> files.best.as_posix(), files.steps("meta0_restart1").as_posix()
        ('outputs/runs/box/best.json', 'outputs/runs/box/runs/meta0_restart1/steps.jsonl')
    """

    __slots__ = ("root",)

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunFiles({str(self.root)!r})"

    settings = property(lambda self: self.root / SETTINGS_JSON, doc="the optimizer's settings")
    data = property(lambda self: self.root / DATA_JSON, doc="the D_sub split and decision settings")
    best = property(lambda self: self.root / BEST_JSON, doc="the result")
    runs = property(lambda self: self.root / _RUNS, doc="the folder of the (meta-critic, restart) runs")
    score_cache = property(lambda self: self.root / _SCORE_CACHE, doc="the run's score cache")
    clip_scores = property(lambda self: self.root / CLIP_SCORES, doc="every clip's score, initial and best")
    frames = property(lambda self: self.root / _FRAMES, doc="the frames the report shows")
    plots = property(lambda self: self.root / _PLOTS, doc="the run's figures")
    evaluations = property(lambda self: self.root / _EVALUATIONS, doc="the log of ``d2r evaluate --run``")
    warnings = property(lambda self: self.root / _WARNINGS, doc="the warnings the run gave")
    report = property(lambda self: self.root / _REPORT, doc="``d2r report``'s page")
    lock = property(lambda self: self.root / _LOCK, doc="the run lock's file")

    def run_folder(self, run: str) -> Path:
        """The folder of one (meta-critic, restart) run, e.g. ``meta0_restart1``."""
        return self.runs / run

    def steps(self, run: str) -> Path:
        """The step log of one run."""
        return self.run_folder(run) / _STEPS

    def step_logs(self) -> dict[str, Path]:
        """Every run's step log there is, by run name, in name order."""
        return {p.parent.name: p for p in sorted(self.runs.glob(f"*/{_STEPS}"))}


def page_assets(page: str | Path) -> Path:
    """The folder of an HTML page's own images, beside it (an optimize run's page or an RL run's, wherever
    ``--out`` put it).

    Examples:
        >>> page_assets("outputs/runs/box/report.html").as_posix()
        'outputs/runs/box/report_files'
    """
    page = Path(page)
    return page.parent / (page.stem + _PAGE_ASSETS)


def read_json(path: str | Path) -> Any:
    """A JSON file's contents (``json.JSONDecodeError``, ``OSError`` as they come: each reader says what a
    damaged file means for it)."""
    return json.loads(Path(path).read_text())


def write_json(path: str | Path, value: Any) -> None:
    """Writes ``value`` as indented JSON (the layout of every JSON file of a run directory)."""
    Path(path).write_text(json.dumps(value, indent=2))


def json_line(entry: Any) -> str:
    """One JSONL line, newline included (what an appending writer writes)."""
    return json.dumps(entry) + "\n"


def append_jsonl(path: str | Path, entry: Any) -> None:
    """Appends ``entry`` as one line to a JSONL log (a kill mid-write cuts at most this line: :func:`read_jsonl`)."""
    with Path(path).open("a") as log:
        log.write(json_line(entry))


@contextlib.contextmanager
def tee_warnings(path: str | Path) -> Iterator[None]:
    """Within it, every warning is shown as usual and also appended to ``path`` (a run's ``warnings.txt``, which
    ``d2r report`` shows).

    Examples:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
        ...     warnings.simplefilter("always")
        ...     with tee_warnings(Path(d) / "warnings.txt"):
        ...         warnings.warn("the critic is a tiny random model")
        ...     "tiny random model" in (Path(d) / "warnings.txt").read_text()
        True
    """
    path = Path(path)
    shown = warnings.showwarning

    def both(message, category, filename, lineno, file=None, line=None):
        shown(message, category, filename, lineno, file, line)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as f:
            f.write(warnings.formatwarning(message, category, filename, lineno, line))

    warnings.showwarning = both
    try:
        yield
    finally:
        warnings.showwarning = shown


def read_jsonl(path: str | Path, *, repair: bool = False) -> list:
    """The entries of a JSONL log (``[]`` when there is none), with the one policy for a cut line.

    Args:
        path: the log.

    Keyword Args:
        repair: the caller is about to append (a resuming run): the file is rewritten with the entries read, so
            that a cut last line is gone and the next line starts on a line of its own.

    Raises:
        ValueError: a line other than the last is not JSON (the log is damaged: no kill leaves that).

    Warns:
        UserWarning: the last line is cut (a process killed while writing it); it is skipped.

    Examples:
        >>> import tempfile, warnings
        >>> with tempfile.TemporaryDirectory() as d:
        ...     log = Path(d) / "steps.jsonl"
        ...     _ = log.write_text(json_line({"step": 0}) + '{"step": 1, "cand')
        ...     with warnings.catch_warnings(record=True) as caught:
        ...         warnings.simplefilter("always")
        ...         entries = read_jsonl(log, repair=True)
        ...     entries, log.read_text(), "cut" in str(caught[0].message)
        ([{'step': 0}], '{"step": 0}\\n', True)
    """
    path = Path(path)
    if not path.is_file():
        return []
    lines = path.read_text().splitlines()
    entries = []
    for i, line in enumerate(lines):
        try:
            entries.append(json.loads(line))
        except json.JSONDecodeError as err:
            if i < len(lines) - 1:
                raise ValueError(f"{path}: line {i + 1} of {len(lines)} is not JSON ({err.msg}); only the last line "
                                 "of a log can be cut (by a process killed while writing it), so the log is "
                                 "damaged.") from None
            warnings.warn(f"{path}: its last line is cut (a process killed while writing it); "
                          + ("dropped from the log." if repair else "read without it."), stacklevel=2)
    if repair:
        path.write_text("".join(json_line(x) for x in entries))
    return entries
