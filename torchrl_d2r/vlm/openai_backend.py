"""The scale path: an OpenAI-compatible chat-completions server (vLLM or SGLang serving Qwen3-VL)."""
from __future__ import annotations

import base64
import math
import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, Video, VLMBackend, VLMError

__all__ = ["OpenAIVLM", "encode_image", "query_payload_messages", "TransientError"]


class TransientError(Exception):
    """A failure worth retrying (timeouts, 429/5xx, broken or incomplete answers)."""


def encode_image(img: np.ndarray) -> str:
    """A ``uint8 [H, W, 3]`` RGB image as a PNG data URL. PNG is lossless and deterministic, so the same
    frame gives the same bytes in every request (what server-side prefix caching keys on)."""
    import cv2

    arr = np.ascontiguousarray(img)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"images must be uint8 [H, W, 3] arrays, got {arr.dtype} {arr.shape}")
    ok, png = cv2.imencode(".png", arr[..., ::-1])  # cv2 writes BGR
    if not ok:
        raise ValueError("could not encode an image as PNG")
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def query_payload_messages(query: Query, *, image_uuids: bool = False, encoded: dict | None = None) -> list[dict]:
    """A query as OpenAI chat messages: several images per user message as data URLs, then text.

    The system prompt, the images and the text before the instruction come first and are byte-identical for
    every instruction on a clip, so a server's prefix cache (vLLM, SGLang) can reuse them. With
    ``image_uuids`` each image part also carries ``"uuid"``: a content hash of the frame, which vLLM uses as
    the image's identity for its multimodal caches instead of hashing the pixels again.

    Args:
        encoded: a frame-hash -> data-URL store, so a frame is PNG-encoded once across requests.
    """
    from torchrl_d2r.vlm.prefix_scoring import frame_key

    content = []
    for item in query.content:
        if isinstance(item, str):
            content.append({"type": "text", "text": item})
            continue
        if isinstance(item, Video):
            raise ValueError("OpenAIVLM: video inputs (RoboReward) are not sent to servers yet — an OpenAI-compatible "
                             "video part needs an encoded video file; use the in-process backend (a model id or "
                             "folder) for video reward models.")
        key = frame_key(item)
        url = encoded.get(key) if encoded is not None else None
        if url is None:
            url = encode_image(item)
            if encoded is not None and len(encoded) < 4096:
                encoded[key] = url
        part = {"type": "image_url", "image_url": {"url": url}}
        if image_uuids:
            part["uuid"] = key.hex()
        content.append(part)
    messages = [{"role": "user", "content": content}]
    if query.system:
        messages.insert(0, {"role": "system", "content": query.system})
    return messages


class OpenAIVLM(VLMBackend):
    """A VLM behind an OpenAI-compatible ``/v1/chat/completions`` endpoint (vLLM, SGLang, ...).

    Scoring asks for one token at temperature 0 with ``logprobs`` / ``top_logprobs`` and reads
    P("1") = e^lp("1") / (e^lp("0") + e^lp("1")) from the answer position — the same decision rule as the
    in-process backend. The generated token is the greedy answer (``ScoreResult.answer``; an empty content is
    malformed). An answer whose top logprobs hold neither digit is returned as one malformed answer
    (``format_ok=False``, ``p1 = nan``), for the critic's :class:`~torchrl_d2r.vlm.base.AnswerRule` to judge. Requests run ``concurrency`` at a time; timeouts, HTTP 429/5xx, connection errors and
    broken or incomplete answers are retried ``retries`` times with exponential backoff, then the query is
    returned unscored (``ScoreResult.error`` set, ``p1 = nan``) — never as a silent 0. Errors that a retry
    cannot fix (HTTP 400/401/403/404) raise :class:`VLMError` at once.

    Args:
        base_url: the server's API root, e.g. ``"http://localhost:8000/v1"``.
        model: the served model name (default: the only/first one the server lists).

    Keyword Args:
        api_key_env: environment variable holding the API key (sent as a bearer token, never logged).
        concurrency: requests in flight at once.
        timeout: seconds per request.
        retries: retries per request after the first try.
        backoff: first retry delay in seconds; doubles each retry.
        top_logprobs: how many alternatives to ask for at the answer position.
        image_uuids: send a content hash as each image's ``uuid`` (vLLM's multimodal cache identity; servers
            that do not know the field ignore it). See ``docs/performance.md`` for checking prefix-cache hits.

    Raises:
        ValueError: the server cannot be reached, or does not serve ``model`` — at construction.
    """

    def __init__(
        self,
        base_url: str,
        model: str | None = None,
        *,
        api_key_env: str = "OPENAI_API_KEY",
        concurrency: int = 8,
        timeout: float = 60.0,
        retries: int = 3,
        backoff: float = 0.5,
        top_logprobs: int = 20,
        image_uuids: bool = False,
    ) -> None:
        super().__init__()
        import httpx

        self.base_url = base_url.rstrip("/")
        self.api_key_env = api_key_env
        self.concurrency = int(concurrency)
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.backoff = float(backoff)
        self.top_logprobs = int(top_logprobs)
        self.image_uuids = bool(image_uuids)
        self._encoded: dict = {}  # frame hash -> data URL: each frame PNG-encoded once
        key = os.environ.get(api_key_env)
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._client = httpx.Client(headers=headers, timeout=self.timeout,
                                    limits=httpx.Limits(max_connections=self.concurrency))
        self._lock = threading.Lock()
        served = self._served_models()
        if model is None:
            if not served:
                raise ValueError(f"OpenAIVLM: the server at {self.base_url} lists no models.")
            model = served[0]
        elif served and model not in served:
            raise ValueError(
                f"OpenAIVLM: the server at {self.base_url} does not serve {model!r}; it serves {served}. "
                "Pass one of those, or start the server with that model."
            )
        self.model = model

    @property
    def name(self) -> str:
        return f"{self.model}@{self.base_url}"

    def _messages(self, query: Query) -> list[dict]:
        # worker threads share the store: dict reads/writes are atomic, a race only encodes a frame twice
        return query_payload_messages(query, image_uuids=self.image_uuids, encoded=self._encoded)

    def __repr__(self) -> str:  # no API key in here
        return f"{type(self).__name__}(base_url={self.base_url!r}, model={self.model!r})"

    # ---- HTTP -----------------------------------------------------------------------------------
    def _served_models(self) -> list[str]:
        import httpx

        try:
            resp = self._client.get(f"{self.base_url}/models", timeout=min(self.timeout, 10.0))
        except httpx.HTTPError as err:
            raise ValueError(
                f"OpenAIVLM: cannot reach an OpenAI-compatible server at {self.base_url} ({type(err).__name__}). "
                "Start one (e.g. `vllm serve Qwen/Qwen3-VL-8B-Instruct --limit-mm-per-prompt '{\"image\": 5}'`) "
                "or fix the URL (it should end in /v1)."
            ) from err
        if resp.status_code in (401, 403):
            raise ValueError(f"OpenAIVLM: {self.base_url} refused the API key (HTTP {resp.status_code}); "
                             f"set it in ${self.api_key_env}.")
        if resp.status_code != 200:
            raise ValueError(f"OpenAIVLM: GET {self.base_url}/models answered HTTP {resp.status_code}.")
        try:
            return [m["id"] for m in resp.json().get("data", [])]
        except (ValueError, KeyError, TypeError) as err:
            raise ValueError(f"OpenAIVLM: {self.base_url}/models did not answer an OpenAI model list.") from err

    def _post_once(self, payload: dict) -> dict:
        import httpx

        try:
            resp = self._client.post(f"{self.base_url}/chat/completions", json=payload)
        except (httpx.TimeoutException, httpx.TransportError) as err:
            raise TransientError(f"{type(err).__name__} talking to {self.base_url}") from err
        if resp.status_code == 429 or resp.status_code >= 500:
            raise TransientError(f"HTTP {resp.status_code} from {self.base_url}")
        if resp.status_code in (401, 403):
            raise VLMError(f"{self.base_url} refused the API key (HTTP {resp.status_code}); set it in "
                           f"${self.api_key_env}.")
        if resp.status_code != 200:
            raise VLMError(f"HTTP {resp.status_code} from {self.base_url}: {resp.text[:300]}")
        try:
            body = resp.json()
            choice = body["choices"][0]
        except (ValueError, KeyError, IndexError, TypeError) as err:
            raise TransientError(f"a broken or incomplete answer from {self.base_url}: {resp.text[:120]!r}") from err
        usage = body.get("usage") or {}
        with self._lock:
            self.stats.tokens_generated += int(usage.get("completion_tokens") or 0)
        return choice

    def _post(self, payload: dict, parse):
        """POST with retries; ``parse(choice)`` may raise :class:`TransientError` to retry too."""
        delay, last = self.backoff, None
        for attempt in range(self.retries + 1):
            if attempt:
                with self._lock:
                    self.stats.retries += 1
                time.sleep(delay)
                delay *= 2
            try:
                return parse(self._post_once(payload))
            except TransientError as err:
                last = err
        raise TransientError(f"{last} (after {self.retries + 1} tries)")

    # ---- scoring --------------------------------------------------------------------------------
    @staticmethod
    def _parse_score(choice: dict) -> ScoreResult:
        # An empty or missing content is an answer that is not "0"/"1" (malformed), whatever finish_reason says:
        # a real vLLM reports "length" when one token is asked for, so finish_reason tells nothing here.
        answer = (choice.get("message") or {}).get("content") or ""
        try:
            top = choice["logprobs"]["content"][0]["top_logprobs"]
        except (KeyError, IndexError, TypeError) as err:
            raise TransientError("the answer carries no logprobs (is the server started with logprobs enabled?)") \
                from err
        lp = {}
        for entry in top:
            token = str(entry.get("token", "")).strip()
            if token in ("0", "1") and token not in lp:
                lp[token] = float(entry["logprob"])
        if not lp:
            # The model answered, just not with a digit anywhere near the top: one malformed answer (the answer
            # rule decides what it counts as), not a server fault — retrying would get the same greedy answer.
            return ScoreResult(p1=math.nan, answer=answer, format_ok=False,
                               error=f"neither '0' nor '1' is among the answer's top logprobs (answer {answer!r})")
        p0 = math.exp(lp["0"]) if "0" in lp else 0.0
        p1 = math.exp(lp["1"]) if "1" in lp else 0.0
        return ScoreResult(p1=p1 / (p0 + p1), p0_raw=p0 if "0" in lp else math.nan,
                           p1_raw=p1 if "1" in lp else math.nan, answer=answer)

    def _score_one(self, query: Query) -> ScoreResult:
        payload = {
            "model": self.model,
            "messages": self._messages(query),
            "max_tokens": 1,
            "temperature": 0.0,
            "logprobs": True,
            "top_logprobs": self.top_logprobs,
        }
        try:
            return self._post(payload, self._parse_score)
        except TransientError as err:
            return ScoreResult(p1=math.nan, error=str(err))

    def _map(self, fn, items):
        if len(items) == 1 or self.concurrency == 1:
            return [fn(x) for x in items]
        with ThreadPoolExecutor(max_workers=min(self.concurrency, len(items))) as pool:
            return list(pool.map(fn, items))

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        return self._map(self._score_one, list(queries))

    # ---- generation -----------------------------------------------------------------------------
    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        def one(query: Query) -> str:
            payload = {"model": self.model, "messages": self._messages(query),
                       "max_tokens": sampling.max_new_tokens, "temperature": sampling.temperature,
                       "top_p": sampling.top_p}
            if sampling.top_k:
                payload["top_k"] = sampling.top_k  # a vLLM/SGLang extension of the OpenAI schema
            if sampling.seed is not None:
                payload["seed"] = sampling.seed

            def parse(choice):
                text = (choice.get("message") or {}).get("content")
                if text is None:
                    raise TransientError("an answer without text")
                return text

            try:
                return self._post(payload, parse)
            except TransientError as err:
                raise VLMError(f"{type(self).__name__}: generation failed: {err}") from err

        return self._map(one, list(queries))

    def close(self) -> None:
        self._client.close()

