"""The backend protocol every VLM implementation offers: P("1") scoring, many instructions per clip,
free-text generation, and counters."""
from __future__ import annotations

import abc
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Literal, Union

import numpy as np

__all__ = [
    "Content",
    "Query",
    "ScoreResult",
    "Video",
    "SamplingParams",
    "BackendStats",
    "VLMBackend",
    "INSTRUCTION_SLOT",
    "VLMError",
    "ANSWER_RULES",
    "AnswerRule",
    "backend_counters",
]

@dataclass(frozen=True, eq=False)
class Video:
    """A video item of a user message: ``uint8 [T, H, W, 3]`` frames shown at ``fps`` (the model sees it as
    one video, with its temporal merging and timestamps, not as separate images — RoboReward was trained so).

    Args:
        frames: the frames.
        fps: their frame rate (the timestamps Qwen3-VL puts in the prompt).
    """

    frames: np.ndarray
    fps: float = 10.0

    def __post_init__(self) -> None:
        f = np.asarray(self.frames)
        if f.dtype != np.uint8 or f.ndim != 4 or f.shape[-1] != 3 or f.shape[0] == 0:
            raise ValueError(f"Video: frames must be uint8 [T >= 1, H, W, 3], got {f.dtype} {f.shape}.")
        if not self.fps > 0:
            raise ValueError(f"Video: fps must be > 0, got {self.fps}.")


#: One item of a user message: an image (``uint8 [H, W, 3]``), a :class:`Video`, or a piece of text.
Content = Union[np.ndarray, Video, str]

#: Where :meth:`VLMBackend.score_instructions` puts each instruction in a query's last text.
INSTRUCTION_SLOT = "{instruction}"


class VLMError(RuntimeError):
    """A backend could not produce an answer (after its retries)."""


@dataclass(frozen=True)
class Query:
    """One single-turn prompt: a system prompt and a user message of images and text, in order.

    Args:
        system: the system prompt.
        content: the user message, e.g. ``(frame_0, ..., frame_4, "Instruction: ...")``.
    """

    system: str
    content: tuple[Content, ...]

    @property
    def images(self) -> list[np.ndarray]:
        return [c for c in self.content if not isinstance(c, (str, Video))]

    @property
    def videos(self) -> list[Video]:
        return [c for c in self.content if isinstance(c, Video)]

    def with_instruction(self, instruction: str) -> Query:
        """This query with :data:`INSTRUCTION_SLOT` in its last text replaced by ``instruction``."""
        *head, last = self.content
        if not isinstance(last, str) or last.count(INSTRUCTION_SLOT) != 1:
            raise ValueError(
                f"Query.with_instruction: the last content item must be text holding {INSTRUCTION_SLOT!r} once; "
                f"got {last!r:.80}."
            )
        return Query(self.system, (*head, last.replace(INSTRUCTION_SLOT, instruction)))


@dataclass
class ScoreResult:
    """The critic's answer to one query, read from the answer position's distribution.

    Args:
        p1: P("1") normalized over the two answers, ``p("1") / (p("0") + p("1"))``; ``nan`` if unscored or if
            the answer could not be read.
        p0_raw: p("0") under the full next-token distribution (``nan`` where unknown).
        p1_raw: p("1") under the full next-token distribution (``nan`` where unknown).
        answer: the greedy answer text (the most likely token, or the server's generated text).
        answer_p_raw: the probability of ``answer`` under the full next-token distribution.
        error: why the query could not be scored (``None`` when it was).
        format_ok: set by readers that judge the answer's format themselves (free text: the Descr. ablation, GVL,
            RoboReward; a server answer whose top logprobs hold neither digit): ``True`` if the expected
            answer was found, ``False`` if the model answered but not in the asked format. ``None`` (the
            logits path): judged from ``answer`` being exactly "0" or "1".

    Examples:
        >>> r = ScoreResult(p1=0.2, p0_raw=0.1, p1_raw=0.025, answer="The")
        >>> r.scored, r.well_formed, round(r.mass, 3)
        (True, False, 0.125)
    """

    p1: float
    p0_raw: float = math.nan
    p1_raw: float = math.nan
    answer: str | None = None
    answer_p_raw: float = math.nan
    error: str | None = None
    format_ok: bool | None = None

    @property
    def scored(self) -> bool:
        """A P("1") exists (the backend answered and the answer position held the two digits)."""
        return self.error is None and not math.isnan(self.p1)

    @property
    def answered(self) -> bool:
        """The model gave an answer (scored, or answered in another format): ``False`` only where the backend
        produced nothing (a server failing after its retries) — a clip that must never be counted."""
        return self.scored or self.format_ok is False

    @property
    def well_formed(self) -> bool:
        """The greedy answer is exactly "0" or "1" (the official code counts anything else as wrong)."""
        if self.format_ok is not None:
            return self.format_ok and self.scored
        return self.answer is not None and self.answer.strip() in ("0", "1")

    @property
    def mass(self) -> float:
        """p("0") + p("1") under the full next-token distribution: how much the model wants to answer a digit
        at all (``nan`` where neither is known; a digit missing from a server's top logprobs counts 0)."""
        known = [p for p in (self.p0_raw, self.p1_raw) if not math.isnan(p)]
        return float(sum(known)) if known else math.nan

    def decision(self, threshold: float = 0.5) -> bool:
        """P("1") > threshold (:func:`decide_success`). 0.5 reproduces greedy decoding between the two answers."""
        if not self.scored:
            raise VLMError(f"cannot decide on an unscored query: {self.error}")
        return decide_success(self.p1, threshold)


def decide_success(p_success, threshold: float, *, valid=None):
    """The critic's decision rule, written once for every caller (a critic's output, an evaluation decided at
    another threshold, the threshold search, the plots): success where P("1") > ``threshold``, and only where
    ``valid`` (scored and well formed; a malformed answer is "no success"). An unscored clip's P("1") is NaN, and
    NaN > threshold is false: it never succeeds. Floats, numpy arrays and torch tensors alike.

    Args:
        p_success: P("1") per clip (NaN where unscored).
        threshold: 0.5 is P("1") > P("0"), greedy decoding between the two answers.

    Keyword Args:
        valid: ``bool`` per clip, the clips that may succeed at all; ``None`` for all of them.

    Examples:
        >>> import numpy as np
        >>> decide_success(np.array([0.7, 0.3, np.nan, 0.9]), 0.5, valid=np.array([True, True, True, False]))
        array([ True, False, False, False])
        >>> decide_success(0.55, 0.6)
        False
    """
    decision = p_success > threshold
    return decision if valid is None else decision & valid


#: The rules for a malformed answer (see :class:`AnswerRule`).
ANSWER_RULES = ("official", "renormalize")
#: the one default answer rule (the official code's), for every config that names one
DEFAULT_ANSWER_RULE = ANSWER_RULES[0]


@dataclass(frozen=True)
class AnswerRule:
    """What a malformed critic answer means. One setting for ``d2r evaluate``, ``d2r optimize``, the objective,
    racing and the reward transform (it lives on the critic: ``VLMSuccessDetector(answer_rule=...)``).

    - ``"official"`` (default, the official Demo2Reward code): the critic's greedy answer must be exactly
      "0" or "1"; anything else is an **error** — a false positive on a negative clip, a false negative on a
      positive one — and the failure case shown to the meta-critic carries the raw answer. In RL it is
      "no success".
    - ``"renormalize"``: the decision is P("1") renormalized over the two answer tokens whatever the greedy
      answer was (this library's behaviour before the official rule was adopted), as an explicit opt-in.

    Under both rules an answer that holds no P("1") at all (free text without the expected answer, a server
    answer whose top logprobs hold neither digit) is malformed and, with the official rule's outcome, an
    **error** for both classes (never a score from answers without digits: a "0" read into it would make every
    negative look right). In RL it is "no success" under both.

    Args:
        mode: ``"official"`` or ``"renormalize"``.
        min_mass: also malformed (under both modes) when p("0") + p("1") < ``min_mass`` — for backends that
            give logits but no trustworthy greedy answer text. 0 turns it off.

    Examples:
        >>> rule = AnswerRule("official")
        >>> rule.malformed(ScoreResult(p1=0.1, p0_raw=0.2, p1_raw=0.02, answer="The"))
        True
        >>> AnswerRule("renormalize").malformed(ScoreResult(p1=0.1, p0_raw=0.2, p1_raw=0.02, answer="The"))
        False
        >>> AnswerRule("renormalize", min_mass=0.5).malformed(ScoreResult(p1=0.1, p0_raw=0.2, p1_raw=0.02))
        True
    """

    mode: Literal["official", "renormalize"] = DEFAULT_ANSWER_RULE
    min_mass: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in ANSWER_RULES:
            raise ValueError(f"AnswerRule: mode must be one of {ANSWER_RULES}, got {self.mode!r}.")
        if not 0.0 <= self.min_mass <= 1.0:
            raise ValueError(f"AnswerRule: min_mass is a probability in [0, 1], got {self.min_mass}.")

    @classmethod
    def of(cls, rule: AnswerRule | str | None) -> AnswerRule:
        """A rule from a rule, a mode name, or ``None`` (the default, ``"official"``)."""
        if rule is None:
            return cls()
        if isinstance(rule, AnswerRule):
            return rule
        return cls(rule)

    @property
    def errors_count_against(self) -> bool:
        """Malformed answers are errors for both classes, not decisions: under ``"official"`` every answer but
        exactly "0"/"1"; under ``"renormalize"`` the answers with no P("1") (or below ``min_mass``), the only ones
        it calls malformed. True under both rules (before 2026-12-22, ``"renormalize"`` decided them 0)."""
        return True

    def malformed(self, result: ScoreResult) -> bool:
        """Whether an answered result is malformed under this rule (an unanswered one is neither: it must be
        refused, not judged)."""
        if not result.answered:
            return False
        if not result.scored:  # answered, but no P("1") to read
            return True
        if self.min_mass > 0 and not math.isnan(result.mass) and result.mass < self.min_mass:
            return True
        if result.format_ok is not None:
            return not result.format_ok
        return self.mode == "official" and result.answer is not None and not result.well_formed

    def as_dict(self) -> dict:
        return {"mode": self.mode, "min_mass": self.min_mass}


@dataclass(frozen=True)
class SamplingParams:
    """Free-text generation settings.

    Args:
        max_new_tokens: token budget of the answer.
        temperature: 0 means greedy.
        top_p: nucleus sampling.
        top_k: top-k sampling (0 = off).
        seed: makes sampling reproducible.
    """

    max_new_tokens: int = 256
    temperature: float = 0.0
    top_p: float = 1.0
    top_k: int = 0
    seed: int | None = None


@dataclass
class BackendStats:
    """Counters a backend keeps; readable any time and logged by the reward transform.

    Args:
        calls: backend calls (score / score_instructions / generate).
        queries_scored: queries scored successfully.
        unscored: queries the backend could not answer (after its retries).
        malformed: answers that were not exactly "0"/"1" (including answers with neither digit among a server's
            top logprobs), whatever the critic's :class:`AnswerRule` then makes of them.
        retries: retried requests (server backend).
        generated: free-text answers generated.
        tokens_generated: tokens in those answers (as the backend counts them).
        prefill_tokens: prompt tokens run through the language model for scoring (in-process backend).
        vision_images: images run through the vision encoder for scoring (in-process backend).
        prefix_hits: clips whose cached image prefix was reused instead of recomputed.
        cache_hits: scores answered from a :class:`~torchrl_d2r.vlm.CachedVLM` without the model.
        seconds: wall time spent inside the backend.
    """

    calls: int = 0
    queries_scored: int = 0
    unscored: int = 0
    malformed: int = 0
    retries: int = 0
    generated: int = 0
    tokens_generated: int = 0
    prefill_tokens: int = 0
    vision_images: int = 0
    prefix_hits: int = 0
    cache_hits: int = 0
    seconds: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class VLMBackend(abc.ABC):
    """A VLM that scores binary answers and generates text.

    Subclasses implement :meth:`_score` and :meth:`_generate`; the public methods count calls and time (under a
    lock, so counts stay exact when several threads call one backend).

    ``concurrent_calls`` says whether calls from several threads at once are safe *and* useful: ``True`` for a
    server client (the requests of all callers are in flight together and the server batches them) and for
    stateless doubles; ``False`` (the default) for an in-process model, which runs one forward at a time and
    keeps caches that are not thread-safe. :class:`~torchrl_d2r.optim.Demo2RewardOptimizer` refuses
    ``parallel_runs > 1`` on a backend that says ``False``.
    """

    concurrent_calls: bool = False
    #: how P("1") is read: ``"logits"`` (the next-token logits, in process), ``"ids"`` / ``"top"`` (a server's
    #: label-token log-probs or its top alternatives, decided on the first clip); ``None`` for a backend that
    #: reads no logits (test doubles) or a server before its first clip
    label_path: str | None = None

    def __init__(self) -> None:
        self.stats = BackendStats()
        self._stats_lock = threading.Lock()
        self._generate_lock = threading.Lock()

    def __getstate__(self) -> dict:
        # locks cannot be pickled or deep-copied; a copy makes its own on first use
        return {k: v for k, v in self.__dict__.items() if k not in ("_stats_lock", "_generate_lock")}

    def _add(self, **counts: float) -> None:
        """Adds to :attr:`stats` under the backend's lock (``+=`` on an attribute is not atomic across threads)."""
        lock = self.__dict__.get("_stats_lock")
        if lock is None:  # a subclass that skipped VLMBackend.__init__
            lock = self.__dict__.setdefault("_stats_lock", threading.Lock())
        with lock:
            for name, n in counts.items():
                setattr(self.stats, name, getattr(self.stats, name) + n)

    @property
    @abc.abstractmethod
    def name(self) -> str:
        """The model's id (hub id, folder or served name)."""

    @abc.abstractmethod
    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        ...

    @abc.abstractmethod
    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        ...

    def _score_instructions(self, query: Query, instructions: Sequence[str]) -> list[ScoreResult]:
        # The plain path; backends that can share the clip's prefix override this.
        return self._score([query.with_instruction(i) for i in instructions])

    def _score_clips(self, queries: Sequence[Query], instruction: str) -> list[ScoreResult]:
        # The plain path; backends that keep clips' prefixes override this.
        return self._score([q.with_instruction(instruction) for q in queries])

    def _count(self, results: list[ScoreResult]) -> list[ScoreResult]:
        scored = malformed = unscored = 0
        for r in results:
            if r.scored:
                scored += 1
                malformed += int(not r.well_formed)
            elif r.answered:  # an answer without the two digits: malformed, not a backend failure
                malformed += 1
            else:
                unscored += 1
        self._add(queries_scored=scored, malformed=malformed, unscored=unscored)
        return results

    def score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        """P("1") for each query (a batch; the answer must be one token, "0" or "1")."""
        start = time.perf_counter()
        self._add(calls=1)
        try:
            return self._count(self._score(list(queries)) if queries else [])
        finally:
            self._add(seconds=time.perf_counter() - start)

    def score_instructions(self, query: Query, instructions: Sequence[str]) -> list[ScoreResult]:
        """P("1") for one clip under many instructions.

        Args:
            query: the clip's query; its last text holds :data:`INSTRUCTION_SLOT` where each
                instruction goes. Everything before the slot (system prompt, images, text) is the
                same for every instruction, which lets a backend compute it once.
            instructions: the candidate instructions.
        """
        start = time.perf_counter()
        self._add(calls=1)
        try:
            return self._count(self._score_instructions(query, list(instructions)) if instructions else [])
        finally:
            self._add(seconds=time.perf_counter() - start)

    def score_clips(self, queries: Sequence[Query], instruction: str) -> list[ScoreResult]:
        """P("1") for many clips under one instruction.

        Args:
            queries: one query per clip, each holding :data:`INSTRUCTION_SLOT` in its last text (as for
                :meth:`score_instructions`), so a backend can reuse a clip's image prefix from an earlier
                call with another instruction.
            instruction: the instruction put into every query.
        """
        start = time.perf_counter()
        self._add(calls=1)
        try:
            return self._count(self._score_clips(list(queries), instruction) if queries else [])
        finally:
            self._add(seconds=time.perf_counter() - start)

    def generate(self, queries: Sequence[Query], sampling: SamplingParams | None = None) -> list[str]:
        """Free text for each query (meta-critic, reasoning ablations)."""
        start = time.perf_counter()
        self._add(calls=1)
        try:
            out = self._generate(list(queries), sampling or SamplingParams()) if queries else []
            self._add(generated=len(out))
            return out
        finally:
            self._add(seconds=time.perf_counter() - start)

    def generate_counted(self, queries: Sequence[Query], sampling: SamplingParams | None = None
                         ) -> tuple[list[str], int]:
        """:meth:`generate`, and the number of tokens this call generated — exact even while other threads use
        the same backend (the difference of :attr:`stats` ``.tokens_generated`` around a call is not, then).

        Backends that know each answer's token count (a server's ``usage``) override
        :meth:`_generate_counted`; the default holds a per-backend lock around the call and reads the difference,
        so on such a backend counted generations run one at a time.

        Examples:
            >>> texts, tokens = meta.generate_counted([query], SamplingParams(max_new_tokens=1000))  # doctest: +SKIP
        """
        start = time.perf_counter()
        self._add(calls=1)
        try:
            texts, tokens = self._generate_counted(list(queries), sampling or SamplingParams()) if queries else ([], 0)
            self._add(generated=len(texts))
            return texts, tokens
        finally:
            self._add(seconds=time.perf_counter() - start)

    def _generate_counted(self, queries: Sequence[Query], sampling: SamplingParams) -> tuple[list[str], int]:
        lock = self.__dict__.get("_generate_lock")
        if lock is None:
            lock = self.__dict__.setdefault("_generate_lock", threading.Lock())
        with lock:
            before = self.stats.tokens_generated
            texts = self._generate(queries, sampling)
            return texts, self.stats.tokens_generated - before

    def close(self) -> None:
        """Releases what the backend holds (connections, model)."""


def backend_counters(backend: VLMBackend) -> dict[str, float | str | None]:
    """What a run reports about its critic backend: malformed answers, retries, unscored queries, queries scored
    and score-cache hits, summed through wrappers (a :class:`~torchrl_d2r.vlm.CachedVLM` counts hits itself and
    its wrapped backend counts what it scored), and how P("1") was read (:attr:`VLMBackend.label_path`, the
    first one a backend or a wrapped one names).

    Args:
        backend: the backend (or a wrapper holding it in ``.backend``).

    Examples:
        >>> backend_counters(vlm)  # doctest: +SKIP
        {'malformed': 3, 'retries': 0, 'unscored': 0, 'queries_scored': 300, 'cache_hits': 0, 'label_path': 'logits'}
    """
    out: dict = {"malformed": 0, "retries": 0, "unscored": 0, "queries_scored": 0, "cache_hits": 0}
    label_path, seen = None, set()
    while isinstance(backend, VLMBackend) and id(backend) not in seen:
        seen.add(id(backend))
        for k in out:
            out[k] += getattr(backend.stats, k)
        label_path = label_path or backend.label_path
        backend = getattr(backend, "backend", None)
    return {**out, "label_path": label_path}
