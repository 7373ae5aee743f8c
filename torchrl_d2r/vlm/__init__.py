"""VLM backends: in-process transformers (default) and OpenAI-compatible servers (vLLM, SGLang).

The backends import transformers and httpx when one is built, so importing the package stays light."""
from __future__ import annotations

from torchrl_d2r.vlm.base import (
    ANSWER_RULES,
    INSTRUCTION_SLOT,
    AnswerRule,
    BackendStats,
    Query,
    SamplingParams,
    ScoreResult,
    VLMBackend,
    VLMError,
    Video,
    decide_success,
)
from torchrl_d2r.vlm.factory import make_backend
from torchrl_d2r.vlm.openai_backend import OpenAIVLM
from torchrl_d2r.vlm.score_cache import CachedVLM, score_key
from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl, is_random_weight_model
from torchrl_d2r.vlm.transformers_backend import TransformersVLM

__all__ = [
    "ANSWER_RULES",
    "INSTRUCTION_SLOT",
    "AnswerRule",
    "BackendStats",
    "CachedVLM",
    "OpenAIVLM",
    "Query",
    "SamplingParams",
    "ScoreResult",
    "TransformersVLM",
    "VLMBackend",
    "VLMError",
    "decide_success",
    "Video",
    "build_tiny_qwen3_vl",
    "is_random_weight_model",
    "make_backend",
    "score_key",
]
