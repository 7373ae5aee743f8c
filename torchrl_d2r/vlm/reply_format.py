"""Constrained generation in the meta-critic's reply format, for models that cannot write it themselves.

The paper's meta-prompt asks for ``Reasoning: ...`` then ``Final Instruction: ...``. A real meta-critic writes
that; the tiny random-weight model writes noise, so none of its proposals would parse and the optimizer's loop
would never score, race, accept or reject one. :class:`MetaReplyFormat` is a ``transformers`` logits processor
that masks every token outside that shape: the reply is ``Reasoning:`` and one sentence of the prompt, then
``Final Instruction:`` and one or more sentences, each taken whole from the current instruction or from the
meta-prompt's guidance lines (:func:`reply_pools`). *Which* sentences, in which order and how many, the model's
own logits decide, token by token, so every proposal is the model's and differs with its sampling seed. The
model stays random: its proposals mean nothing.

A model folder opts in with a file :data:`REPLY_FORMAT_FILE` (``d2r tiny-vlm --in-format`` writes it);
:class:`~torchrl_d2r.vlm.transformers_backend.TransformersVLM` then applies the processor to every prompt that
asks for that format (:func:`asks_for_reply_format`); the critic's own prompts are answered as before.
"""
from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

import torch

__all__ = ["REPLY_FORMAT_FILE", "MetaReplyFormat", "asks_for_reply_format", "reply_candidates", "reply_pools",
           "reads_reply_format", "write_reply_format"]

#: The model-folder file that turns constrained meta-critic replies on.
REPLY_FORMAT_FILE = "d2r_reply_format.json"
_SENTENCE = re.compile(r"[A-Z][^\n<>{}]*?[.!?](?=\s|$)")


def write_reply_format(model_dir: str | Path) -> Path:
    """Marks ``model_dir`` so that its generations follow :class:`MetaReplyFormat`; returns the file."""
    path = Path(model_dir) / REPLY_FORMAT_FILE
    path.write_text(json.dumps({"format": "meta-critic reply", "why": "a random-weight model cannot write it; "
                                "its replies are sentences of its own prompt, chosen by its logits"}, indent=2))
    return path


def reads_reply_format(model_dir: str | Path) -> bool:
    """Whether ``model_dir`` holds :data:`REPLY_FORMAT_FILE`."""
    return (Path(model_dir) / REPLY_FORMAT_FILE).is_file()


def query_texts(query) -> list[str]:
    """A :class:`~torchrl_d2r.vlm.base.Query`'s texts: its system prompt and the text items of its message."""
    return [query.system, *(c for c in query.content if isinstance(c, str))]


def asks_for_reply_format(query) -> bool:
    """Whether a :class:`~torchrl_d2r.vlm.base.Query`'s text asks for a ``Final Instruction:`` line (the
    meta-critic's prompt does; the critic's does not)."""
    return any("Final Instruction:" in t for t in query_texts(query))


def reply_candidates(texts: Sequence[str], *, min_words: int = 4, max_words: int = 40) -> list[str]:
    """The whole sentences of ``texts`` a constrained reply may use, in order of appearance, each once.

    Examples:
        >>> reply_candidates(["* Specify what to ignore.\\nCurrent Critic instruction:\\nSay 1 if the lid is on."])
        ['Specify what to ignore.', 'Say 1 if the lid is on.']
    """
    out: dict[str, None] = {}
    for text in texts:
        for match in _SENTENCE.finditer(text):
            s = match.group(0).strip()
            if min_words <= len(s.split()) <= max_words:
                out[s] = None
    return list(out)


def reply_pools(texts: Sequence[str]) -> tuple[list[str], list[str]]:
    """The sentences a reply's reasoning may use (any of the prompt's) and those its instruction may use: the
    text after a line that ends in "instruction:" (the current instruction) and the guidance lines (``* ...``).
    Where the prompt has neither, the instruction may use any of its sentences.

    Examples:
        >>> reasons, words = reply_pools(["You are the Meta-Critic, an expert.\\n* Specify what to ignore.",
        ...                               "Current Critic instruction:\\nSay 1 if the lid is on the box."])
        >>> words
        ['Say 1 if the lid is on the box.', 'Specify what to ignore.']
        >>> len(reasons)
        3
    """
    current, guidance = [], []
    for text in texts:
        head, sep, tail = text.rpartition("instruction:\n")
        if sep and tail:
            current.append(tail)
        guidance += [line[2:] for line in text.splitlines() if line.startswith("* ")]
    reasons = reply_candidates(texts)
    words = reply_candidates([*current, *guidance], min_words=1)
    return reasons, words or reasons


class MetaReplyFormat:
    """A ``transformers`` logits processor: ``Reasoning: <s>\\nFinal Instruction: <s> [<s> ...]`` and the end,
    every ``<s>`` a whole sentence of ``candidates`` (each used once).

    Args:
        tokenizer: the model's tokenizer.
        candidates: the sentences (:func:`reply_candidates`).
        prompt_length: the prompt's length in tokens (generation starts there; left padding included).
        max_new_tokens: the generation budget: a sentence starts only where it and the end token still fit.
        eos_token_id: the token that ends the reply.

    :meth:`allowed` is the rule; ``__call__`` masks the scores with it, row by row.
    """

    def __init__(self, tokenizer, reasons: Sequence[str], instruction_sentences: Sequence[str], *,
                 prompt_length: int, max_new_tokens: int, eos_token_id: int) -> None:
        if not reasons or not instruction_sentences:
            raise ValueError("MetaReplyFormat: no candidate sentences (the prompt holds no whole sentence).")
        enc = lambda text: tokenizer.encode(text, add_special_tokens=False)  # noqa: E731
        self.heads = [enc("Reasoning:"), enc("\nFinal Instruction:")]

        def token_sentences(texts):
            # after a head or another sentence a sentence starts with a space; prefixes of longer ones are dropped
            # so that a sentence ends exactly where its tokens do
            seqs = sorted({tuple(enc(" " + c)) for c in texts}, key=len)
            return [list(s) for i, s in enumerate(seqs) if not any(t[:len(s)] == s for t in seqs[i + 1:])]

        self.pools = [token_sentences(reasons), token_sentences(instruction_sentences)]
        self.prompt_length = int(prompt_length)
        self.max_new_tokens = int(max_new_tokens)
        self.eos = int(eos_token_id)

    def allowed(self, new: Sequence[int]) -> list[int]:
        """The tokens that may follow the reply so far (``new``: the generated ids)."""
        pos = 0
        for section, head in enumerate(self.heads):
            if len(new) - pos < len(head):
                return [head[len(new) - pos]]
            pos += len(head)
            count, used, pool = 0, set(), self.pools[section]
            # the end token's place, and in the reasoning the next head's and one sentence's
            reserve = 1 + (len(self.heads[1]) + min(len(p) for p in self.pools[1]) if section == 0 else 0)
            while True:  # the section's sentences
                rest = list(new[pos:])
                live = [i for i, s in enumerate(pool) if i not in used and s[:len(rest)] == rest[:len(s)]
                        and pos + len(s) + reserve <= self.max_new_tokens]
                done = [i for i in live if len(rest) >= len(pool[i])]
                if done:
                    used.add(done[0])
                    pos += len(pool[done[0]])
                    count += 1
                    if section == 0:  # one reasoning sentence, then the next head
                        break
                    continue
                if rest and not live and section == 0:  # no reasoning sentence fitted: the next head began
                    break
                if rest:  # inside a sentence
                    return sorted({pool[i][len(rest)] for i in live})
                starts = {pool[i][0] for i in live}
                if section == 0:
                    return sorted(starts) or [self.heads[1][0]]
                return sorted(starts | {self.eos}) if count else (sorted(starts) or [self.eos])
        return [self.eos]

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        mask = torch.full_like(scores, float("-inf"))
        for row in range(input_ids.shape[0]):
            mask[row, self.allowed(input_ids[row, self.prompt_length:].tolist())] = 0.0
        return scores + mask
