"""vLLM's cache counters, read from its Prometheus ``/metrics`` endpoint: how much of each prompt was computed.

A candidate instruction scored on D_sub sends one request per clip. Everything before the instruction (the
system prompt, the clip's frames) is the same for every candidate, so after the first candidate vLLM's prefix
cache should serve it, and its multimodal cache should serve every frame. :func:`cache_delta` turns two readings
of the counters into those fractions (``benchmarks/vllm_backend.py`` and ``tests/test_vllm_server.py`` use it).

Examples:
    >>> text = '''vllm:prompt_tokens_total{engine="0",model_name="tiny"} 1000.0
    ... vllm:prompt_tokens_by_source_total{engine="0",model_name="tiny",source="local_cache_hit"} 750.0
    ... vllm:prompt_tokens_by_source_total{engine="0",model_name="tiny",source="local_compute"} 250.0
    ... vllm:mm_cache_queries_total{engine="0",model_name="tiny"} 50.0
    ... vllm:mm_cache_hits_total{engine="0",model_name="tiny"} 50.0'''
    >>> counters = parse_metrics(text)
    >>> delta = cache_delta({}, counters)
    >>> delta.prompt_tokens, delta.computed_tokens, delta.prefix_hit_rate, delta.mm_hit_rate
    (1000, 250, 0.75, 1.0)
"""
from __future__ import annotations

import re
import urllib.request
from dataclasses import dataclass

__all__ = ["CacheDelta", "cache_delta", "parse_metrics", "read_metrics"]

_LINE = re.compile(r'^(?P<name>[a-zA-Z_:][a-zA-Z0-9_:]*)(?:\{(?P<labels>[^}]*)\})?\s+(?P<value>\S+)$')
# the counters read, by the key they are stored under (a label filter where one name holds several)
_WANTED = {
    "prompt_tokens": ("vllm:prompt_tokens_total", None),
    "cache_hit_tokens": ("vllm:prompt_tokens_by_source_total", 'source="local_cache_hit"'),
    "computed_tokens": ("vllm:prompt_tokens_by_source_total", 'source="local_compute"'),
    "mm_queries": ("vllm:mm_cache_queries_total", None),
    "mm_hits": ("vllm:mm_cache_hits_total", None),
    "requests": ("vllm:request_success_total", None),
}


def parse_metrics(text: str) -> dict[str, float]:
    """The cache counters of a Prometheus text dump (summed over engines and models).

    Raises:
        ValueError: the text holds none of vLLM's prompt-token counters (not a vLLM ``/metrics`` page).
    """
    out = dict.fromkeys(_WANTED, 0.0)
    seen = False
    for line in text.splitlines():
        match = _LINE.match(line.strip())
        if match is None:
            continue
        for key, (name, label) in _WANTED.items():
            if match["name"] == name and (label is None or label in (match["labels"] or "")):
                out[key] += float(match["value"])
                seen = seen or key == "prompt_tokens"
    if not seen:
        raise ValueError("no vllm:prompt_tokens_total counter in these metrics: is this a vLLM server's /metrics "
                         "page (vLLM >= 0.10)?")
    return out


def read_metrics(url: str, *, timeout: float = 10.0) -> dict[str, float]:
    """The counters of the server at ``url`` (its ``/v1`` base URL or its root)."""
    root = url.rstrip("/").removesuffix("/v1")
    with urllib.request.urlopen(f"{root}/metrics", timeout=timeout) as response:
        return parse_metrics(response.read().decode())


@dataclass(frozen=True)
class CacheDelta:
    """What the server did between two readings.

    Args:
        prompt_tokens: prompt tokens of the requests served.
        cache_hit_tokens: those served from the prefix cache.
        computed_tokens: those prefilled (``prompt_tokens - cache_hit_tokens``).
        mm_queries: images looked up in the multimodal cache.
        mm_hits: images found there (their vision encoding reused).
        requests: requests finished.
    """

    prompt_tokens: int
    cache_hit_tokens: int
    computed_tokens: int
    mm_queries: int
    mm_hits: int
    requests: int

    @property
    def prefix_hit_rate(self) -> float:
        return self.cache_hit_tokens / self.prompt_tokens if self.prompt_tokens else 0.0

    @property
    def mm_hit_rate(self) -> float:
        return self.mm_hits / self.mm_queries if self.mm_queries else 0.0


def cache_delta(before: dict[str, float], after: dict[str, float]) -> CacheDelta:
    """The counters' growth from ``before`` to ``after`` (two :func:`read_metrics` readings)."""
    return CacheDelta(**{k: int(round(after[k] - before.get(k, 0.0))) for k in _WANTED})
