"""Honest, clearly named test doubles for VLM backends (never presented as VLMs), synthetic demos, and the
MetaWorld env behind the brightness double."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import DemoEpisode
from torchrl_d2r.envs import make_env
from torchrl_d2r.transforms import VLMRewardTransform
from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, VLMBackend

__all__ = ["LastFrameBrightnessBackend", "UnscoredBackend", "KeywordThresholdCritic", "ProseAnswerCritic",
           "ListMetaCritic", "ScriptedTextBackend", "progress_demos", "make_brightness_reward_env", "make_pixel_env"]


class LastFrameBrightnessBackend(VLMBackend):
    """Scores a query by the brightness of its last image: P("1") = mean pixel value / 255.

    It lets a test check *which* frames a component sent (e.g. that a reward transform scores the
    episode's final observation) without a model. It records every query it receives.
    """

    def __init__(self) -> None:
        super().__init__()
        self.queries: list[Query] = []

    @property
    def name(self) -> str:
        return "last-frame-brightness (test double)"

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        self.queries.extend(queries)
        out = []
        for q in queries:
            p = float(np.asarray(q.images[-1], dtype=np.float64).mean() / 255.0)
            out.append(ScoreResult(p1=p, p0_raw=1 - p, p1_raw=p, answer="1" if p > 0.5 else "0"))
        return out

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        return ["" for _ in queries]


class UnscoredBackend(VLMBackend):
    """Answers every query as unscored, like a server that failed after all its retries."""

    @property
    def name(self) -> str:
        return "always-unscored (test double)"

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        return [ScoreResult(p1=float("nan"), error="scripted server failure") for _ in queries]

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        raise NotImplementedError


def make_brightness_reward_env(max_steps: int = 4, seed: int = 0):
    """A MetaWorld env with 32 px critic frames and the VLM reward transform on the brightness double
    (module level, so spawned ParallelEnv workers can build it)."""
    from torchrl.envs import TransformedEnv


    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="push the mug", image_size=32)
    env = make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=max_steps, seed=seed)
    return TransformedEnv(env, VLMRewardTransform(critic))


def make_pixel_env(max_steps: int = 4, seed: int = 0):
    """A MetaWorld coffee-push env with 32 px critic frames and no reward transform (module level, for spawned
    ParallelEnv workers)."""

    return make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=max_steps, seed=seed)


KEYWORDS = ("lid", "closed", "fully", "never")


class KeywordThresholdCritic(VLMBackend):
    """A critic whose errors depend on the instruction text and on the clip's state.

    The clip's state is the brightness of its last frame (synthetic demos encode task progress in it).
    The instruction sets how strict the critic is: each of the words ``lid``, ``closed``, ``fully``,
    ``never`` in the "Instruction:" line raises the brightness it needs to say "1" by 0.2, from 0.3. So a
    vague instruction gives false positives on almost-done clips, two keywords match a success threshold
    of 0.7 exactly, and more make it miss successes (all four: it never fires, the degenerate prompt).
    """

    def __init__(self) -> None:
        super().__init__()
        self.instructions_seen: list[str] = []

    @property
    def name(self) -> str:
        return "keyword-threshold critic (test double)"

    @staticmethod
    def threshold(instruction: str) -> float:
        words = instruction.lower().replace(".", " ").split()
        return 0.3 + 0.2 * sum(k in words for k in KEYWORDS)

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        out = []
        for q in queries:
            text = q.content[-1]
            instruction = text.split("Instruction: ", 1)[1].split("\n", 1)[0]
            self.instructions_seen.append(instruction)
            state = float(np.asarray(q.images[-1], dtype=np.float64).mean() / 255.0)
            p = 1.0 if state > self.threshold(instruction) else 0.0
            p = 0.02 + 0.96 * p
            out.append(ScoreResult(p1=p, p0_raw=1 - p, p1_raw=p, answer="1" if p > 0.5 else "0"))
        return out

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        raise NotImplementedError


class ProseAnswerCritic(KeywordThresholdCritic):
    """The keyword-threshold critic, except that an instruction holding ``prose_word`` makes it answer in prose:
    its greedy answer is "The" (the start of a sentence), with little probability on the digits and more on "0"
    than on "1" — P("0") = 0.10, P("1") = 0.01 under the full distribution, so P("1") renormalized over the two
    answers is 0.09. That is the measured case of issue 21: renormalized, such a critic never says 1 and has a
    perfect TNR; under the official rule every answer is an error.

    Args:
        prose_word: the word (in the "Instruction:" line) that makes it answer in prose.
        answer_text: ``False`` returns no answer text at all (a logit-only backend).
    """

    P0, P1 = 0.10, 0.01

    def __init__(self, prose_word: str = "describe", *, answer_text: bool = True) -> None:
        super().__init__()
        self.prose_word = prose_word
        self.answer_text = answer_text

    @property
    def name(self) -> str:
        return "prose-answer keyword-threshold critic (test double)"

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        out = super()._score(queries)
        for i, q in enumerate(queries):
            instruction = q.content[-1].split("Instruction: ", 1)[1].split("\n", 1)[0]
            if self.prose_word in instruction.lower().split():
                out[i] = ScoreResult(p1=self.P1 / (self.P0 + self.P1), p0_raw=self.P0, p1_raw=self.P1,
                                     answer="The", answer_p_raw=0.8)
            if not self.answer_text:
                out[i].answer = None
        return out


class ListMetaCritic(VLMBackend):
    """A meta-critic that proposes instructions from a fixed list, in order (cycling), as well-formed replies.

    An entry starting with ``"RAW:"`` is sent as-is (to test replies that do not parse). ``fail_after``
    raises after that many proposals, like a process killed mid-run. It records the queries it receives.
    """

    def __init__(self, proposals: Sequence[str], *, name: str = "list meta-critic (test double)",
                 fail_after: int | None = None) -> None:
        super().__init__()
        self.proposals = list(proposals)
        self._name = name
        self.fail_after = fail_after
        self.queries: list[Query] = []
        self.count = 0

    @property
    def name(self) -> str:
        return self._name

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        raise NotImplementedError

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        out = []
        for q in queries:
            if self.fail_after is not None and self.count >= self.fail_after:
                raise KeyboardInterrupt("scripted kill")
            self.queries.append(q)
            p = self.proposals[self.count % len(self.proposals)]
            self.count += 1
            text = p[4:] if p.startswith("RAW:") else f"Reasoning: try this.\nFinal Instruction: {p}"
            self.stats.tokens_generated += len(text.split())  # whitespace words stand in for tokens
            out.append(text)
        return out


def progress_demos(n: int = 3, T: int = 20, success_from: float = 0.7, size: int = 8):
    """Synthetic demos whose frame brightness is task progress t / (T - 1); success once progress >= 0.7."""

    demos = []
    for e in range(n):
        progress = np.arange(T) / (T - 1)
        frames = np.stack([np.full((size, size, 3), int(round(255 * x)), np.uint8) for x in progress])
        # DemoEpisode.success is LeRobot's next.success: row t is the state after frame t's action, which frame
        # t + 1 shows; D_sub's (frame-aligned) label of frame t is then exactly progress[t] >= success_from
        next_success = np.append(progress[1:], progress[-1]) >= success_from
        demos.append(DemoEpisode(e, next_success, {"cam": frames}))
    return demos


class ScriptedTextBackend(VLMBackend):
    """Answers generation requests with scripted texts, in order (cycling), and records the queries; scoring
    answers P("1") = 0.5. For the parsing paths of reward models that read free text (GVL, RoboReward, Descr.)."""

    def __init__(self, texts: Sequence[str]) -> None:
        super().__init__()
        self.texts = list(texts)
        self.queries: list[Query] = []
        self._i = 0

    @property
    def name(self) -> str:
        return "scripted-text (test double)"

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        self.queries.extend(queries)
        return [ScoreResult(p1=0.5, answer="1") for _ in queries]

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        out = []
        for q in queries:
            self.queries.append(q)
            out.append(self.texts[self._i % len(self.texts)])
            self._i += 1
        return out
