"""The paper's instructions as presets: the generic ones it started from and the ones Demo2Reward discovered.

The texts live in ``presets.json`` beside this module, copied from the paper's supplementary section
"Discovered Instructions" (the file cites the source and states the one normalisation applied: runs of
whitespace collapsed to one space). A preset is named after the task — ``"metaworld/coffee-push"`` is
the discovered instruction of the paper's main experiments, ``"metaworld/coffee-push#2"`` and ``#3``
the alternatives of its robustness analysis, ``"metaworld/coffee-push#initial"`` the generic
instruction before optimization.

Wherever an instruction is accepted (``d2r evaluate --instruction``, ``d2r optimize
--initial-instruction``, :class:`~torchrl_d2r.transforms.VLMRewardTransform`, the recipes'
``reward.instruction``), ``"preset:NAME"`` stands for the preset's text, and ``"run:PATH"`` for the optimized
instruction of a ``d2r optimize`` run (its directory or its ``best.json``) (:func:`resolve_instruction`).
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_d2r.critics.best_json import read_best_instruction
from torchrl_d2r.run_files import BEST_JSON

__all__ = ["PRESET_PREFIX", "RUN_PREFIX", "Preset", "list_presets", "get_preset", "preset", "resolve_instruction"]

PRESET_PREFIX = "preset:"
RUN_PREFIX = "run:"
_DATA = Path(__file__).with_name("presets.json")


@dataclass(frozen=True)
class Preset:
    """One instruction printed in the paper.

    Args:
        name: the preset's name, e.g. ``"metaworld/coffee-push#2"``.
        task: the project's task name (``"metaworld/coffee-push"``, ``"robosuite/can"``, ``"real/lid-on-pot"``).
        paper_task: the task as the paper names it (``"Coffee-Push"``).
        which: ``"discovered"``, ``"discovered, alternative 2"`` or ``"before Demo2Reward (generic)"``.
        paper_box: where the text is printed: the heading above the box and ``"before"``/``"after"``.
        text: the instruction.
    """

    name: str
    task: str
    paper_task: str
    which: str
    paper_box: dict[str, str]
    text: str

    @property
    def first_words(self) -> str:
        """The text's first words, for listings."""
        words = self.text.split()
        return " ".join(words[:10]) + (" …" if len(words) > 10 else "")


@functools.cache
def _load() -> tuple[dict[str, Any], dict[str, Preset]]:
    doc = json.loads(_DATA.read_text(encoding="utf-8"))
    presets = {p["name"]: Preset(**p) for p in doc["presets"]}
    return doc, presets


def list_presets() -> list[Preset]:
    """Every preset, in the paper's order.

    Examples:
        >>> [p.name for p in list_presets()][:2]
        ['metaworld/assembly#initial', 'metaworld/assembly']
    """
    return list(_load()[1].values())


def get_preset(name: str) -> Preset:
    """The preset called ``name`` (a leading ``"preset:"`` is allowed).

    Raises:
        ValueError: an unknown name; the message lists the known ones (``d2r presets`` shows them too).
    """
    key = name.removeprefix(PRESET_PREFIX).strip()
    presets = _load()[1]
    if key not in presets:
        raise ValueError(
            f"unknown instruction preset {key!r}. Known presets: {', '.join(presets)} "
            "(`d2r presets` lists them with their first words)."
        )
    return presets[key]


def preset(name: str) -> str:
    """The text of the preset called ``name``.

    Args:
        name: e.g. ``"metaworld/coffee-push"`` (the discovered instruction), ``"metaworld/coffee-push#2"``,
            ``"metaworld/coffee-push#initial"``.

    Examples:
        >>> preset("metaworld/coffee-push").startswith("The robot's task is to push a white mug")
        True
    """
    return get_preset(name).text


def resolve_instruction(text: str | None) -> str | None:
    """Maps ``"preset:NAME"`` to the preset's text and ``"run:PATH"`` to the optimized instruction of a
    ``d2r optimize`` run (``PATH``: its directory or its ``best.json``); any other string (and ``None``) passes
    through unchanged.

    Args:
        text: an instruction, ``"preset:NAME"`` or ``"run:PATH"``.

    Raises:
        ValueError: ``"preset:NAME"`` with an unknown name (listing the known ones), or a ``best.json`` without
            an instruction.
        FileNotFoundError: ``"run:PATH"`` where no ``best.json`` is.

    Examples:
        >>> resolve_instruction("preset:metaworld/box-close#3").startswith('Output "1" if in the last frame')
        True
        >>> resolve_instruction("Is the box closed?")
        'Is the box closed?'
    """
    if text is not None and text.startswith(PRESET_PREFIX):
        return preset(text)
    if text is not None and text.startswith(RUN_PREFIX):
        path = text[len(RUN_PREFIX):].strip()
        if not path:
            raise ValueError('instruction "run:" names no run: use "run:PATH" with a `d2r optimize` run directory '
                             f"or its {BEST_JSON}.")
        return read_best_instruction(path)
    return text
