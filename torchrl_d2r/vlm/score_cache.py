"""A persistent (model, clip, instruction) -> score cache in front of any backend."""
from __future__ import annotations

import hashlib
import math
import sqlite3
import threading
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
    uncached (the meta-critic samples). ``stats.cache_hits`` counts the answers given without a fresh score (read
    from the file, or a key asked again in the same call); the wrapped backend's own counters stay on
    ``backend.stats``.

    Several threads may share one cache (parallel optimization runs): the file is read and written under a lock,
    and a key that another thread is scoring right now is waited for, not scored again — so the wrapped backend
    scores each key once and the counters are those of the same calls made one after another.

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
        # one connection for every thread, each use under self._db_lock (sqlite3 objects are not thread-safe)
        self._db = sqlite3.connect(str(self.path), check_same_thread=False)
        self._db_lock = threading.Lock()
        self._inflight: dict[str, threading.Event] = {}  # keys some thread is scoring now
        self._db.execute("CREATE TABLE IF NOT EXISTS scores (key TEXT PRIMARY KEY, p1 REAL, p0_raw REAL, "
                         "p1_raw REAL, answer TEXT, answer_p_raw REAL)")
        self._db.commit()

    @property
    def name(self) -> str:
        return self.backend.name

    @property
    def concurrent_calls(self) -> bool:  # type: ignore[override]
        return bool(getattr(self.backend, "concurrent_calls", False))

    def __len__(self) -> int:
        with self._db_lock:
            return int(self._db.execute("SELECT COUNT(*) FROM scores").fetchone()[0])

    def _lookup(self, keys: Sequence[str]) -> dict[str, ScoreResult]:
        """The stored results of ``keys`` (call under ``_db_lock``)."""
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
        """Stores the scored ones of ``items`` (call under ``_db_lock``)."""
        self._db.executemany("INSERT OR REPLACE INTO scores VALUES (?, ?, ?, ?, ?, ?)",
                             [(k, r.p1, r.p0_raw, r.p1_raw, r.answer, r.answer_p_raw) for k, r in items if r.scored])
        self._db.commit()

    def _cached(self, keys: list[str], score_missing) -> list[ScoreResult]:
        results: dict[str, ScoreResult] = {}
        scored_here = 0
        first: dict[str, int] = {}  # the first query holding each key (a key asked twice is scored once)
        for i, k in enumerate(keys):
            first.setdefault(k, i)
        todo = list(first)
        while todo:
            mine, theirs = [], []
            with self._db_lock:
                results.update(self._lookup(todo))
                for k in todo:
                    if k in results:
                        continue
                    if k in self._inflight:
                        theirs.append(self._inflight[k])
                    else:  # claimed: other threads asking for it now wait for this call
                        self._inflight[k] = threading.Event()
                        mine.append(k)
            if mine:
                try:
                    fresh = score_missing([first[k] for k in mine])
                    scored_here += len(mine)
                    with self._db_lock:
                        self._store(list(zip(mine, fresh)))
                    results.update(zip(mine, fresh))  # unscored markers too: this call returns them
                finally:
                    with self._db_lock:
                        for k in mine:
                            self._inflight.pop(k).set()
            for event in theirs:
                event.wait()
            # keys another thread was scoring: read now; one it could not score (unscored) is tried here again
            todo = [k for k in todo if k not in results]
        self._add(cache_hits=len(keys) - scored_here)
        return [results[k] for k in keys]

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
        with self._db_lock:
            self._db.close()
        self.backend.close()
