"""A persistent (model, clip, instruction) -> score cache in front of any backend."""
from __future__ import annotations

import hashlib
import math
import sqlite3
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, Video, VLMBackend
from torchrl_d2r.vlm.prefix_scoring import frame_key

__all__ = ["CachedVLM", "score_key"]


def score_key(model: str, query: Query, instruction: str = "") -> str:
    """The cache key of one score: the model's name, the system prompt, every image's content hash and text
    item of the user message, and the instruction put into its slot."""
    h = hashlib.blake2b(digest_size=20)
    for part in (model, query.system):
        h.update(part.encode() + b"\0")
    for item in query.content:
        if isinstance(item, str):
            h.update(item.encode() + b"\1")
        elif isinstance(item, Video):
            h.update(frame_key(np.asarray(item.frames)) + repr(float(item.fps)).encode() + b"\4")
        else:
            h.update(frame_key(item) + b"\2")
    h.update(b"\3" + instruction.encode())
    return h.hexdigest()


def _num(x) -> float:
    return math.nan if x is None else float(x)


class CachedVLM(VLMBackend):
    """Wraps a backend with an on-disk score cache (SQLite), so nothing is scored twice: a resumed
    optimization, a repeated candidate, or ``d2r evaluate`` on a finished run reads the stored P("1").

    Only scored results are stored, with the greedy answer and the raw p("0"), p("1"), so a cached score is
    judged by the critic's :class:`~torchrl_d2r.vlm.base.AnswerRule` exactly as a fresh one. An unscored marker
    (and an answer without the two digits) is asked again next time; what a call scored before a failure is
    stored, so a rerun after a server died pays only for the rest. Generation is passed through
    uncached (the meta-critic samples). ``stats.cache_hits`` counts the answers read from the cache; the
    wrapped backend's own counters stay on ``backend.stats``.

    Args:
        backend: the backend that scores cache misses.
        path: the SQLite file (created with its folder).

    Examples:
        >>> vlm = CachedVLM(TransformersVLM("Qwen/Qwen3-VL-8B-Instruct"),  # doctest: +SKIP
        ...                 "runs/box/score_cache.sqlite")
    """

    def __init__(self, backend: VLMBackend, path: str | Path) -> None:
        super().__init__()
        self.backend = backend
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(self.path))
        self._db.execute("CREATE TABLE IF NOT EXISTS scores (key TEXT PRIMARY KEY, p1 REAL, p0_raw REAL, "
                         "p1_raw REAL, answer TEXT, answer_p_raw REAL)")
        self._db.commit()

    @property
    def name(self) -> str:
        return self.backend.name

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM scores").fetchone()[0])

    def _lookup(self, keys: Sequence[str]) -> dict[str, ScoreResult]:
        found: dict[str, ScoreResult] = {}
        unique = list(dict.fromkeys(keys))
        for start in range(0, len(unique), 500):
            part = unique[start:start + 500]
            rows = self._db.execute(f"SELECT * FROM scores WHERE key IN ({','.join('?' * len(part))})", part)
            for key, p1, p0, p1r, answer, ap in rows:  # SQLite keeps nan as NULL
                found[key] = ScoreResult(p1=_num(p1), p0_raw=_num(p0), p1_raw=_num(p1r), answer=answer,
                                         answer_p_raw=_num(ap))
        return found

    def _store(self, items: Sequence[tuple[str, ScoreResult]]) -> None:
        self._db.executemany("INSERT OR REPLACE INTO scores VALUES (?, ?, ?, ?, ?, ?)",
                             [(k, r.p1, r.p0_raw, r.p1_raw, r.answer, r.answer_p_raw) for k, r in items if r.scored])
        self._db.commit()

    def _cached(self, keys: list[str], score_missing) -> list[ScoreResult]:
        found = self._lookup(keys)
        missing = [i for i, k in enumerate(keys) if k not in found]
        first, seen = [], set()
        for i in missing:  # a key asked twice in one call is scored once
            if keys[i] not in seen:
                seen.add(keys[i])
                first.append(i)
        self.stats.cache_hits += len(keys) - len(missing)
        if first:
            fresh = score_missing(first)
            self._store([(keys[i], r) for i, r in zip(first, fresh)])
            found.update({keys[i]: r for i, r in zip(first, fresh) if r.scored})
            unscored = {keys[i]: r for i, r in zip(first, fresh) if not r.scored}
            return [found.get(k) or unscored[k] for k in keys]
        return [found[k] for k in keys]

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        keys = [score_key(self.name, q) for q in queries]
        return self._cached(keys, lambda idx: self.backend.score([queries[i] for i in idx]))

    def _score_clips(self, queries: Sequence[Query], instruction: str) -> list[ScoreResult]:
        keys = [score_key(self.name, q, instruction) for q in queries]
        return self._cached(keys, lambda idx: self.backend.score_clips([queries[i] for i in idx], instruction))

    def _score_instructions(self, query: Query, instructions: Sequence[str]) -> list[ScoreResult]:
        keys = [score_key(self.name, query, i) for i in instructions]
        return self._cached(keys, lambda idx: self.backend.score_instructions(query, [instructions[i] for i in idx]))

    def _count(self, results: list[ScoreResult]) -> list[ScoreResult]:
        return results  # the wrapped backend counts what it scores; hits are in stats.cache_hits

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        return self.backend.generate(queries, sampling)

    def close(self) -> None:
        self._db.close()
        self.backend.close()
