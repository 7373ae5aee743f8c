"""Honest, clearly named test doubles for VLM backends (never presented as VLMs)."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, VLMBackend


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

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.transforms import VLMRewardTransform

    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="push the mug", image_size=32)
    env = make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=max_steps, seed=seed)
    return TransformedEnv(env, VLMRewardTransform(critic))


def make_pixel_env(max_steps: int = 4, seed: int = 0):
    from torchrl_d2r.envs import make_env

    return make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=max_steps, seed=seed)
