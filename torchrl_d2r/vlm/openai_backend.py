"""The scale path: an OpenAI-compatible chat-completions server (vLLM or SGLang serving Qwen3-VL)."""
from __future__ import annotations

import base64
import math
import os
import threading
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, Video, VLMBackend, VLMError
from torchrl_d2r.vlm.prefix_scoring import frame_key

#: how :class:`OpenAIVLM` reads the label tokens' log-probs (its ``label_logprobs``)
LABEL_LOGPROBS = ("auto", "ids", "top")

__all__ = ["OpenAIVLM", "encode_image", "query_payload_messages", "TransientError", "ENV_DEFAULTS",
           "client_setting"]


class TransientError(Exception):
    """A failure worth retrying (timeouts, 429/5xx, broken or incomplete answers)."""


class _TimedOut(TransientError):
    """A request that got no answer within its time (the server may be stuck, not just failing)."""


#: The client settings a user can set without code: keyword -> (environment variable, default, type, lowest value).
#: An explicit argument wins over the variable, the variable over the default. ``deadline`` 0 means none.
ENV_DEFAULTS: dict[str, tuple[str, float | int, type, float]] = {
    "timeout": ("D2R_TIMEOUT", 20.0, float, 0.0),
    "generate_timeout": ("D2R_GENERATE_TIMEOUT", 300.0, float, 0.0),
    "retries": ("D2R_RETRIES", 2, int, 0),
    "concurrency": ("D2R_CONCURRENCY", 8, int, 1),
    "deadline": ("D2R_DEADLINE", 0.0, float, 0.0),
}


def client_setting(name: str, value: float | int | None = None) -> float | int:
    """One server-client setting: ``value`` if given, else its environment variable, else the default.

    Args:
        name: ``"timeout"``, ``"generate_timeout"``, ``"retries"``, ``"concurrency"`` or ``"deadline"`` (see
            :data:`ENV_DEFAULTS`).
        value: the explicit value (a keyword argument or a CLI flag), or ``None``.

    Raises:
        ValueError: a value (or environment variable) that is not a number, or is out of range; the
            message names the variable.

    Examples:
        >>> client_setting("retries", 0)
        0
    """
    var, default, kind, low = ENV_DEFAULTS[name]
    source = f"{name}="
    if value is None:
        raw = os.environ.get(var, "").strip()
        if not raw:
            return default
        source = f"${var}"
        try:
            value = kind(raw)
        except ValueError:
            raise ValueError(f"{source} must be {'an integer' if kind is int else 'a number'}, got {raw!r}.") from None
    value = kind(value)
    # timeouts must be > 0 (0 would never wait); the others >= their lowest value
    positive = name.endswith("timeout")
    if (positive and not value > 0) or not value >= low:
        raise ValueError(f"{source} must be {'> 0' if positive else f'>= {low}'}, got {value}.")
    return value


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

    Scoring asks for one token at temperature 0 and reads P("1") = e^lp("1") / (e^lp("0") + e^lp("1")) from the
    answer position — the same decision rule as the in-process backend. Where the server returns the log-probs
    of chosen token ids (vLLM's ``logprob_token_ids``), it asks for exactly those of "0" and "1" (their ids from
    the server's ``/tokenize``, as the in-process backend reads those two tokens): P("1") is then exact whatever
    else the model would say (``label_path == "ids"``). Elsewhere (SGLang, other OpenAI-compatible servers) it
    reads them from the ``top_logprobs`` alternatives (``label_path == "top"``), where a digit outside them is
    unknown. ``label_logprobs="auto"`` detects the path once, on the first clip, and says which it took (a
    warning, and :attr:`label_path`). The generated token is the greedy answer (``ScoreResult.answer``; an empty
    content is malformed). An answer whose top logprobs hold neither digit is returned as one malformed answer
    (``format_ok=False``, ``p1 = nan``), for the critic's :class:`~torchrl_d2r.vlm.base.AnswerRule` to judge.
    Requests run ``concurrency`` at a time per client, whichever threads send them: several callers sharing one
    client (parallel optimization runs, env workers) keep at most ``concurrency`` requests in flight together, so
    size it to what the server batches (see ``docs/optimizer.md``, "Parallel runs"). Timeouts, HTTP 429/5xx,
    connection errors and broken or incomplete answers are retried ``retries`` times with exponential backoff,
    then the query is returned unscored (``ScoreResult.error`` set, ``p1 = nan``) — never as a silent 0. Errors
    that a retry cannot fix (HTTP 400/401/403/404) raise :class:`VLMError` at once.

    Time is bounded three ways, so a server that accepts connections and never answers fails in about a minute,
    not after every clip has waited: each try waits at most ``timeout`` seconds (with the defaults a clip gets
    3 tries of 20 s: more than a minute is an error); once ``stall_limit`` clips in a row have timed out on every
    try, the server is taken as stuck and :class:`VLMError` is raised (queued clips are not sent); and all
    requests together stop at ``deadline`` seconds after the first one (:class:`VLMError`). Generation (the
    meta-critic's replies of up to 1000 tokens) waits ``generate_timeout`` per try instead (default 300 s).

    ``timeout``, ``generate_timeout``, ``retries``, ``concurrency`` and ``deadline`` left at ``None`` come from
    the environment variables ``D2R_TIMEOUT``, ``D2R_GENERATE_TIMEOUT``, ``D2R_RETRIES``, ``D2R_CONCURRENCY`` and
    ``D2R_DEADLINE`` (the ``d2r`` flags ``--timeout`` ... set them explicitly), else 20 s, 300 s, 2, 8 and no
    deadline.

    Args:
        base_url: the server's API root, e.g. ``"http://localhost:8000/v1"``.
        model: the served model name (default: the only/first one the server lists).

    Keyword Args:
        api_key_env: environment variable holding the API key (sent as a bearer token, never logged).
        concurrency: requests in flight at once (default 8; ``$D2R_CONCURRENCY``).
        timeout: seconds one try of a scoring request may take (default 20; ``$D2R_TIMEOUT``).
        generate_timeout: seconds one try of a generation request may take (default 300;
            ``$D2R_GENERATE_TIMEOUT``).
        retries: retries per request after the first try (default 2; ``$D2R_RETRIES``).
        deadline: seconds all requests together may take, from the first one; ``0`` is none (default none;
            ``$D2R_DEADLINE``).
        stall_limit: clips in a row that time out on every try before the server is taken as stuck (default
            ``max(concurrency, 3)``: one round of requests in flight).
        backoff: first retry delay in seconds; doubles each retry.
        top_logprobs: how many alternatives to ask for at the answer position (the ``"top"`` path).
        label_logprobs: ``"auto"`` (the label tokens' own log-probs where the server gives them, else the top
            alternatives), ``"ids"`` (require them) or ``"top"`` (never ask).
        constrain_answer: opt-in: the scoring request allows only the two label tokens (vLLM's
            ``allowed_token_ids``, ids from ``/tokenize``), so the greedy answer is always "0" or "1" — the larger
            of P("0"), P("1") — and no served answer is malformed. P("1") is unchanged (vLLM's log-probs are the
            model's, before the restriction). Off by default: the official rule counts an answer other than
            "0"/"1" as an error, and a constrained server would hide those (``docs/vllm.md``, "Which path
            decides").
        image_uuids: send a content hash as each image's ``uuid`` (vLLM's multimodal cache identity; servers
            that do not know the field ignore it). See ``docs/performance.md`` for checking prefix-cache hits.

    Raises:
        ValueError: the server cannot be reached, or does not serve ``model`` — at construction; a setting
            (or its environment variable) out of range.
    """

    concurrent_calls = True  # callers' requests share the client's slots; the server batches them

    def __init__(
        self,
        base_url: str,
        model: str | None = None,
        *,
        api_key_env: str = "OPENAI_API_KEY",
        concurrency: int | None = None,
        timeout: float | None = None,
        generate_timeout: float | None = None,
        retries: int | None = None,
        deadline: float | None = None,
        stall_limit: int | None = None,
        backoff: float = 0.5,
        top_logprobs: int = 20,
        image_uuids: bool = False,
        label_logprobs: str = "auto",
        constrain_answer: bool = False,
    ) -> None:
        super().__init__()
        import httpx

        self.base_url = base_url.rstrip("/")
        try:  # a malformed address is the caller's error, named here, not an httpx traceback at the first request
            parsed = httpx.URL(self.base_url)
            if parsed.scheme not in ("http", "https") or not parsed.host:
                raise httpx.InvalidURL("not an http(s) URL with a host")
        except httpx.InvalidURL as err:
            raise ValueError(f"OpenAIVLM: base_url {base_url!r} is not a server address ({err}); give one such as "
                             "'http://localhost:8000/v1'.") from err
        self.api_key_env = api_key_env
        self.concurrency = int(client_setting("concurrency", concurrency))
        self.timeout = float(client_setting("timeout", timeout))
        self.generate_timeout = float(client_setting("generate_timeout", generate_timeout))
        self.retries = int(client_setting("retries", retries))
        self.deadline = float(client_setting("deadline", deadline)) or None
        self.stall_limit = int(stall_limit) if stall_limit is not None else max(self.concurrency, 3)
        if self.stall_limit < 1:
            raise ValueError(f"OpenAIVLM: stall_limit must be >= 1, got {stall_limit}.")
        self._started: float | None = None  # monotonic time of the first request (the deadline counts from it)
        self._stalled_clips = 0  # clips in a row that timed out on every try
        self._abort: str | None = None  # why queued requests must not be sent any more
        self.backoff = float(backoff)
        self.top_logprobs = int(top_logprobs)
        self.image_uuids = bool(image_uuids)
        if label_logprobs not in LABEL_LOGPROBS:
            raise ValueError(f"OpenAIVLM: label_logprobs must be one of {LABEL_LOGPROBS}, got {label_logprobs!r}.")
        self.label_logprobs = label_logprobs
        self.constrain_answer = bool(constrain_answer)
        #: how P("1") is read: "ids" (the label tokens' own log-probs) or "top" (the top alternatives); None
        #: until the first clip is scored
        self.label_path: str | None = None
        self._label_ids: dict[str, int] = {}
        self._detect_lock = threading.Lock()  # the first clip decides the path; the others wait for it
        self._encoded: dict = {}  # frame hash -> data URL: each frame PNG-encoded once
        key = os.environ.get(api_key_env)
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._client = httpx.Client(headers=headers, timeout=self.timeout,
                                    limits=httpx.Limits(max_connections=self.concurrency))
        self._lock = threading.Lock()
        self._answered = 0  # requests the server answered (HTTP 200): a refused connection after one is a crash
        # the client's request slots, shared by every thread that calls it: ``concurrency`` bounds the requests in
        # flight for all callers together (each call's own worker pool only feeds them)
        self._slots = threading.BoundedSemaphore(self.concurrency)
        self._active_calls = 0  # calls in progress: a new call resets the stall state only when it is alone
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

    # ---- the answer's label tokens ---------------------------------------------------------------
    def _tokenize_labels(self) -> dict[str, int]:
        """``{"0": id, "1": id}`` from the server's ``/tokenize`` (vLLM's, at the server root), or ``{}`` where it
        has none or a digit is not one token."""
        import httpx

        root = self.base_url.removesuffix("/v1")
        ids = {}
        for digit in "01":
            try:
                resp = self._client.post(f"{root}/tokenize", json={"model": self.model, "prompt": digit,
                                                                   "add_special_tokens": False},
                                         timeout=min(self.timeout, 10.0))
                tokens = resp.json().get("tokens") if resp.status_code == 200 else None
            except (httpx.HTTPError, ValueError, AttributeError):
                return {}
            if not isinstance(tokens, list) or len(tokens) != 1:
                return {}
            ids[digit] = int(tokens[0])
        return ids

    def _score_payload(self, query: Query, path: str) -> dict:
        payload = {"model": self.model, "messages": self._messages(query), "max_tokens": 1, "temperature": 0.0,
                   "logprobs": True}
        if path == "ids":
            payload["logprob_token_ids"] = [self._label_ids["0"], self._label_ids["1"]]
        else:
            payload["top_logprobs"] = self.top_logprobs
        if self.constrain_answer:
            payload["allowed_token_ids"] = [self._label_ids["0"], self._label_ids["1"]]
        return payload

    def _detect_label_path(self, query: Query) -> ScoreResult | None:
        """Decides :attr:`label_path` on the first clip (once, under the lock); returns that clip's result when
        the probe scored it on the ids path."""
        with self._detect_lock:
            if self.label_path is not None:
                return None
            wants_ids = self.label_logprobs != "top" or self.constrain_answer
            self._label_ids = self._tokenize_labels() if wants_ids else {}
            if self.constrain_answer and not self._label_ids:
                raise VLMError(f"OpenAIVLM: constrain_answer=True needs the label tokens' ids from the server's "
                               f"/tokenize and its allowed_token_ids (vLLM); {self.base_url} gives no ids. Use "
                               "constrain_answer=False.")
            result = None
            if self._label_ids and self.label_logprobs != "top":
                try:
                    choice, _ = self._post_once(self._score_payload(query, "ids"))
                    entries = choice["logprobs"]["content"][0]["top_logprobs"]
                    found = {str(e.get("token", "")).strip() for e in entries}
                    if {"0", "1"} <= found:  # the server honoured the ids: both labels came back
                        result = self._parse_score(choice)
                except (TransientError, VLMError, KeyError, IndexError, TypeError):
                    result = None
            self.label_path = "ids" if result is not None else "top"
            if self.label_logprobs == "ids" and self.label_path != "ids":
                raise VLMError(f"OpenAIVLM: label_logprobs='ids', but {self.base_url} does not return the log-probs "
                               "of chosen token ids (vLLM's logprob_token_ids, with /tokenize); use 'auto' or "
                               "'top'.")
            warnings.warn(f"{self.name}: P(\"1\") is read from " + (
                "the label tokens' own log-probs (exact)" if self.label_path == "ids" else
                f"the top {self.top_logprobs} alternatives (" + ("label_logprobs='top')" if self.label_logprobs == "top"
                                                                 else "the server gives no label-token log-probs)"))
                + ("; answers constrained to \"0\"/\"1\" (constrain_answer=True)" if self.constrain_answer else ""),
                stacklevel=3)
            return result

    # ---- HTTP -----------------------------------------------------------------------------------
    def _served_models(self) -> list[str]:
        import httpx

        wait = min(self.timeout, 10.0)
        try:
            resp = self._client.get(f"{self.base_url}/models", timeout=wait)
        except httpx.TimeoutException as err:
            raise ValueError(
                f"OpenAIVLM: the server at {self.base_url} accepted the connection but did not answer GET /models "
                f"within {wait:g} s. It may be stuck or still loading the model; check its log, or raise the "
                "`timeout` (or $D2R_TIMEOUT)."
            ) from err
        except httpx.HTTPError as err:
            raise ValueError(
                f"OpenAIVLM: cannot reach an OpenAI-compatible server at {self.base_url} "
                f"({type(err).__name__}: {err}). "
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
            raise ValueError(f"OpenAIVLM: {self.base_url}/models did not answer an OpenAI model list "
                             f"({type(err).__name__}: {err}).") from err

    def _post_once(self, payload: dict, timeout: float | None = None) -> tuple[dict, int]:
        """One request; the answer's first choice and its ``usage.completion_tokens``."""
        import httpx

        try:
            # waiting for a slot is not part of the request's time: the timeout starts once it is sent
            with self._slots:
                resp = self._client.post(f"{self.base_url}/chat/completions", json=payload,
                                         timeout=self.timeout if timeout is None else timeout)
        except httpx.TimeoutException as err:
            raise _TimedOut(f"no answer within {self.timeout if timeout is None else timeout:g} s from "
                            f"{self.base_url} ({type(err).__name__})") from err
        except httpx.TransportError as err:
            hint = ""
            if isinstance(err, httpx.ConnectError) and self._answered:
                # it answered before: nothing listens on the port any more, so the server stopped or crashed
                hint = (f"; it answered {self._answered} request(s) before and now refuses connections: the "
                        "server has stopped or crashed, see its log (scripts/vllm_server.sh writes "
                        "outputs/vllm/server-PORT.log)")
            raise TransientError(f"{type(err).__name__} talking to {self.base_url}: {err}{hint}") from err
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
        tokens = int((body.get("usage") or {}).get("completion_tokens") or 0)
        self._add(tokens_generated=tokens)
        with self._lock:
            self._answered += 1
        return choice, tokens

    # ---- time limits ----------------------------------------------------------------------------
    def _time_left(self) -> float | None:
        """Seconds until the deadline (``None``: no deadline); raises :class:`VLMError` once it, or a stuck
        server, means no more requests may be sent."""
        if self._abort is not None:
            raise VLMError(self._abort)
        if self.deadline is None:
            return None
        with self._lock:
            if self._started is None:
                self._started = time.monotonic()
        left = self.deadline - (time.monotonic() - self._started)
        if left <= 0:
            with self._lock:
                self._abort = self._abort or (
                    f"OpenAIVLM: the deadline of {self.deadline:g} s for all requests to {self.base_url} passed. "
                    "Raise it (`deadline` or $D2R_DEADLINE, 0 = none) or check why the server is slow.")
            raise VLMError(self._abort)
        return left

    def _clip_done(self, stalled: bool) -> None:
        """Counts clips that timed out on every try; ``stall_limit`` in a row means the server is stuck."""
        with self._lock:
            self._stalled_clips = self._stalled_clips + 1 if stalled else 0
            if stalled and self._stalled_clips >= self.stall_limit and self._abort is None:
                self._abort = (
                    f"OpenAIVLM: the server at {self.base_url} answered none of the last {self._stalled_clips} "
                    f"clips within {self.timeout:g} s per try ({self.retries + 1} tries each): it accepts "
                    "connections but does not answer (stuck, overloaded, or still loading the model?). Check the "
                    "server's log; if a clip really takes longer, raise the `timeout` (or $D2R_TIMEOUT).")
        if self._abort is not None:
            raise VLMError(self._abort)

    def _post(self, payload: dict, parse, timeout: float | None = None, *, with_tokens: bool = False):
        """POST with retries (each try waits ``timeout``, default ``self.timeout``); ``parse(choice)`` may raise
        :class:`TransientError` to retry too. ``with_tokens``: return ``(parsed, completion tokens)``.

        Raises:
            TransientError: every try failed (``_TimedOut`` if every try timed out).
            VLMError: the deadline passed, or the server was found stuck, before an answer came.
        """
        delay, last, timeouts = self.backoff, None, 0
        timeout = self.timeout if timeout is None else timeout
        for attempt in range(self.retries + 1):
            left = self._time_left()
            if attempt:
                self._add(retries=1)
                time.sleep(delay if left is None else min(delay, left))
                delay *= 2
                left = self._time_left()
            try:
                choice, tokens = self._post_once(payload, timeout if left is None else min(timeout, left))
                return (parse(choice), tokens) if with_tokens else parse(choice)
            except TransientError as err:
                last = err
                timeouts += isinstance(err, _TimedOut)
        kind = _TimedOut if timeouts == self.retries + 1 else TransientError
        raise kind(f"{last} (after {self.retries + 1} tries)")

    # ---- scoring --------------------------------------------------------------------------------
    @staticmethod
    def _parse_score(choice: dict) -> ScoreResult:
        # An empty or missing content is an answer that is not "0"/"1" (malformed), whatever finish_reason says:
        # a real vLLM reports "length" when one token is asked for, so finish_reason tells nothing here.
        answer = (choice.get("message") or {}).get("content") or ""
        try:
            first = choice["logprobs"]["content"][0]
            top = first["top_logprobs"]
        except (KeyError, IndexError, TypeError) as err:
            raise TransientError("the answer carries no logprobs (is the server started with logprobs enabled?)") \
                from err
        # The answer is the first generated token, as in process (the argmax of the next-token distribution): a
        # content "1." whose first token is "1" is the answer "1" (docs/optimizer.md, "Only the first answer
        # token is read"). An empty content stays empty (malformed), whatever token the logprobs name.
        token = first.get("token") if isinstance(first, dict) else None
        if isinstance(token, str) and token.strip() and answer.strip().startswith(token.strip()):
            answer = token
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
        try:
            probed = self._detect_label_path(query) if self.label_path is None else None
            if probed is not None:
                self._clip_done(stalled=False)
                return probed
            result = self._post(self._score_payload(query, self.label_path), self._parse_score)
        except TransientError as err:
            self._clip_done(stalled=isinstance(err, _TimedOut))
            return ScoreResult(p1=math.nan, error=str(err))
        self._clip_done(stalled=False)
        return result

    def _map(self, fn, items):
        with self._lock:
            if self._active_calls == 0:  # a new call gives a recovered server a new chance (not one that
                self._abort, self._stalled_clips = None, 0  # another caller's requests still find stuck)
            self._active_calls += 1
        try:
            if len(items) == 1 or self.concurrency == 1:
                return [fn(x) for x in items]
            with ThreadPoolExecutor(max_workers=min(self.concurrency, len(items))) as pool:
                futures = [pool.submit(fn, x) for x in items]
                try:
                    return [f.result() for f in futures]
                except BaseException:
                    for f in futures:  # a stuck server or a passed deadline: send nothing more
                        f.cancel()
                    raise
        finally:
            with self._lock:
                self._active_calls -= 1

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        return self._map(self._score_one, list(queries))

    # ---- generation -----------------------------------------------------------------------------
    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        return self._generate_counted(queries, sampling)[0]

    def _generate_counted(self, queries: Sequence[Query], sampling: SamplingParams) -> tuple[list[str], int]:
        # each answer's usage.completion_tokens: exact while other threads share the client
        def one(query: Query) -> tuple[str, int]:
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
                return self._post(payload, parse, timeout=self.generate_timeout, with_tokens=True)
            except TransientError as err:
                raise VLMError(f"{type(self).__name__}: generation failed: {err}") from err

        out = self._map(one, list(queries))
        return [text for text, _ in out], sum(n for _, n in out)

    def close(self) -> None:
        self._client.close()

