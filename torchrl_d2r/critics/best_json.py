"""A ``d2r optimize`` run's result file, ``best.json``, as the critics read it: below the optimizer (which writes
it) and the RL glue (which reads it), so that reading an optimized instruction imports neither."""
from __future__ import annotations

import json
from pathlib import Path

from torchrl_d2r.run_files import BEST_JSON, RunFiles, read_json

__all__ = ["BEST_JSON", "read_best", "read_best_instruction"]


def read_best(run: str | Path) -> dict:
    """A ``d2r optimize`` run's ``best.json``, checked: a dict with an ``"instruction"`` text.

    Args:
        run: the run directory, or its ``best.json`` itself.

    Raises:
        FileNotFoundError: no such file (a run writes ``best.json`` when its last restart finishes).
        ValueError: the file is not JSON or holds no instruction.
    """
    path = Path(run)
    if path.is_dir() or not path.suffix:
        path = RunFiles(path).best
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: give a `d2r optimize` run directory (or its {BEST_JSON}); "
                                f"a run writes {BEST_JSON} when its last restart finishes (rerun the same "
                                "`d2r optimize` command to resume an interrupted one).")
    try:
        best = read_json(path)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err}); rerun `d2r optimize` on its run directory to "
                         "rewrite it.") from err
    instruction = best.get("instruction") if isinstance(best, dict) else None
    if not isinstance(instruction, str) or not instruction.strip():
        raise ValueError(f"{path} holds no \"instruction\" text: it is not a {BEST_JSON} written by `d2r optimize`.")
    return best


def read_best_instruction(run: str | Path) -> str:
    """The optimized instruction of a ``d2r optimize`` run: its ``best.json``'s ``"instruction"``.

    The one reader of ``best.json`` (``d2r evaluate --run``, the recipes' ``reward.best_json``, the
    ``"run:PATH"`` instructions of :func:`~torchrl_d2r.critics.presets.resolve_instruction`), with
    :func:`read_best`.

    Args:
        run: the run directory, or its ``best.json`` itself.

    Raises:
        FileNotFoundError: no such file (a run writes ``best.json`` when its last restart finishes).
        ValueError: the file is not JSON or holds no instruction.

    Examples:
        >>> instruction = read_best_instruction("outputs/runs/box-close")  # doctest: +SKIP
    """
    return read_best(run)["instruction"]
