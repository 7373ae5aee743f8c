"""A meta-critic without a language model, for the ablation "does the meta-critic's reasoning matter?".

:class:`PresetEditProposer` answers the meta-critic's query with one random edit of the current instruction, drawn
from the paper's optimized prompts (:mod:`torchrl_d2r.critics.presets`): it appends a sentence of theirs, swaps
one of the instruction's sentences for one of theirs, or drops one of its sentences. It reads the current
instruction from the query and nothing else — not the demo, the confusion summary or the mistakes — so the
optimizer's accept rule (TNR + 0.01·TPR must improve) does all the work. Against an LLM meta-critic on the same
demos and budget, it says how much the meta-critic's reading of the mistakes adds. ``d2r optimize --meta
preset-edits`` uses it; every reply says it is a random edit.

Examples:
    >>> from torchrl_d2r.vlm import Query, SamplingParams
    >>> proposer = PresetEditProposer(task="metaworld/box-close")
    >>> query = Query("system", ("Current Critic instruction:\\nIs the box closed?",))
    >>> reply = proposer.generate([query], SamplingParams(seed=3))[0]
    >>> reply.startswith("Reasoning: none (a random edit, no language model:")
    True
    >>> "Final Instruction: " in reply
    True
"""
from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from torchrl_d2r.critics.presets import list_presets
from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, VLMBackend, VLMError

__all__ = ["PRESET_EDITS", "PresetEditProposer", "sentences"]

#: The ``--meta`` spec that selects it.
PRESET_EDITS = "preset-edits"
_CURRENT = "Current Critic instruction:\n"
_SPLIT = re.compile(r"(?<=[.!?])\s+")


def sentences(text: str) -> list[str]:
    """``text`` cut after each ``.``, ``!`` or ``?`` that a space follows.

    Examples:
        >>> sentences("Check the lid. Output 1 if it is on! Else 0.")
        ['Check the lid.', 'Output 1 if it is on!', 'Else 0.']
    """
    return [s.strip() for s in _SPLIT.split(text.strip()) if s.strip()]


class PresetEditProposer(VLMBackend):
    """Random edits of the current instruction, with sentences of the paper's optimized prompts.

    Keyword Args:
        task: take the sentences from this task's presets (e.g. ``"metaworld/box-close"``); every preset's when
            ``None`` or when the task has none.

    Each request is seeded by its ``SamplingParams.seed`` (the optimizer draws one per step), so a seeded
    optimization proposes the same edits again. It only generates: scoring with it is an error.
    """

    concurrent_calls = True  # stateless: parallel runs may share it

    def __init__(self, *, task: str | None = None) -> None:
        super().__init__()

        presets = [p for p in list_presets() if task is not None and p.task == task] or list_presets()
        self.task = task if any(p.task == task for p in presets) else None
        self.pool = list(dict.fromkeys(s for p in presets for s in sentences(p.text)))

    @property
    def name(self) -> str:
        return f"{PRESET_EDITS} ({self.task or 'all presets'}; random edits, no language model)"

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        raise VLMError(f"{self.name} proposes instructions; it is not a critic. Give a model as the `critic`.")

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        rng = np.random.default_rng(sampling.seed)
        return [self._edit(self._current(q), rng) for q in queries]

    @staticmethod
    def _current(query: Query) -> str:
        for item in query.content:
            if isinstance(item, str) and item.startswith(_CURRENT):
                return item[len(_CURRENT):]
        raise VLMError("PresetEditProposer: the query holds no 'Current Critic instruction:' part; it answers "
                       "the optimizer's meta-critic queries (torchrl_d2r.optim.prompts.build_meta_query) only.")

    def _edit(self, instruction: str, rng: np.random.Generator) -> str:
        own = sentences(instruction) or [instruction.strip()]
        ops = ["append", "replace"] + (["drop"] if len(own) > 1 else [])
        op = ops[int(rng.integers(len(ops)))]
        new = self.pool[int(rng.integers(len(self.pool)))]
        at = int(rng.integers(len(own)))
        if op == "append":
            edited = [*own, new]
        elif op == "replace":
            edited = [*own[:at], new, *own[at + 1:]]
        else:
            edited = [*own[:at], *own[at + 1:]]
        what = {"append": f"appended {new!r}", "replace": f"sentence {at + 1} replaced by {new!r}",
                "drop": f"sentence {at + 1} dropped"}[op]
        return f"Reasoning: none (a random edit, no language model: {what}).\nFinal Instruction: {' '.join(edited)}"
