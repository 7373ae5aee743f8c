"""A minimal OpenAI-compatible server over any in-process backend (``d2r serve``).

For smoke runs and tests of the server path without vLLM: it answers ``GET /v1/models`` and
``POST /v1/chat/completions`` (system + user messages with base64 data-URL images and text). A one-token
request with ``logprobs`` is answered from the backend's next-token distribution (the "0"/"1" logprobs and
the greedy token); longer requests generate text. For real throughput serve Qwen3-VL with vLLM or SGLang.
"""
from __future__ import annotations

import base64
import json
import math
import threading
import time
import uuid
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from torchrl_d2r.vlm.base import Query, SamplingParams, VLMBackend

__all__ = ["make_server", "decode_image", "payload_query", "chat_completion", "send_json"]


def send_json(handler: BaseHTTPRequestHandler, code: int, body: dict) -> None:
    """Answers ``handler``'s request with ``body`` as JSON and status ``code`` (this server's and the test
    servers' one way to reply)."""
    data = json.dumps(body).encode()
    handler.send_response(code)
    handler.send_header("Content-Type", "application/json")
    handler.send_header("Content-Length", str(len(data)))
    handler.end_headers()
    handler.wfile.write(data)


def decode_image(url: str) -> np.ndarray:
    """A ``data:image/...;base64,`` URL as a ``uint8 [H, W, 3]`` RGB array."""
    import cv2

    if not url.startswith("data:image/") or ";base64," not in url:
        raise ValueError("only base64 data URLs are supported for images")
    raw = np.frombuffer(base64.b64decode(url.split(";base64,", 1)[1]), dtype=np.uint8)
    img = cv2.imdecode(raw, cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("could not decode an image")
    return np.ascontiguousarray(img[..., ::-1])


def payload_query(messages: list[dict]) -> Query:
    """OpenAI chat messages (one system, one user turn) as a :class:`Query`."""
    system, content = "", []
    for message in messages:
        parts = message.get("content")
        if isinstance(parts, str):
            parts = [{"type": "text", "text": parts}]
        if message.get("role") == "system":
            system += "".join(p.get("text", "") for p in parts)
        elif message.get("role") == "user":
            for p in parts:
                if p.get("type") == "text":
                    content.append(p["text"])
                elif p.get("type") == "image_url":
                    content.append(decode_image(p["image_url"]["url"]))
        else:
            raise ValueError(f"unsupported message role {message.get('role')!r}")
    return Query(system, tuple(content))


def chat_completion(backend: VLMBackend, query: Query, req: dict, *, name: str) -> dict:
    """The OpenAI ``chat.completion`` answer of ``backend`` to one request: a one-token request with ``logprobs``
    is scored (the "0"/"1" logprobs and the greedy token), anything else generates text.

    Args:
        backend: the in-process backend that answers.
        query: the request's messages (:func:`payload_query`).
        req: the request body (``max_tokens``, ``logprobs``, sampling fields).

    Keyword Args:
        name: the model name put in the answer.
    """
    max_tokens = int(req.get("max_tokens") or 16)
    if max_tokens == 1 and req.get("logprobs"):
        r = backend.score([query])[0]
        top = [{"token": "0", "logprob": math.log(max(r.p0_raw, 1e-45))},
               {"token": "1", "logprob": math.log(max(r.p1_raw, 1e-45))}]
        if r.answer not in ("0", "1"):
            top.insert(0, {"token": r.answer, "logprob": math.log(max(r.answer_p_raw, 1e-45))})
        top.sort(key=lambda e: -e["logprob"])
        text = r.answer
        logprobs = {"content": [{"token": text, "logprob": top[0]["logprob"], "top_logprobs": top}]}
        completion_tokens = 1
    else:
        sampling = SamplingParams(
            max_new_tokens=max_tokens, temperature=float(req.get("temperature", 1.0)),
            top_p=float(req.get("top_p", 1.0)), top_k=int(req.get("top_k", 0)), seed=req.get("seed"),
        )
        (text,), completion_tokens = backend.generate_counted([query], sampling)
        logprobs = None
    return {
        "id": f"chatcmpl-{uuid.uuid4().hex[:12]}",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": name,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                     "logprobs": logprobs, "finish_reason": "length"}],
        "usage": {"completion_tokens": completion_tokens},
    }


def make_server(backend: VLMBackend, *, host: str = "127.0.0.1", port: int = 0, model_name: str | None = None):
    """A ``ThreadingHTTPServer`` serving ``backend``; call ``serve_forever()`` on it.

    Args:
        backend: the in-process backend to serve.

    Keyword Args:
        host: interface to bind (loopback by default).
        port: 0 picks a free port (read it from ``server.server_address``).
        model_name: the name ``/v1/models`` lists (default: the backend's).
    """
    name = model_name or backend.name
    lock = threading.Lock()  # one forward at a time: the model is not thread-safe

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):  # quiet
            pass

        def _send(self, code: int, body: dict) -> None:
            send_json(self, code, body)

        def do_GET(self):  # noqa: N802
            if self.path.rstrip("/") == "/v1/models":
                self._send(200, {"object": "list", "data": [{"id": name, "object": "model"}]})
            else:
                self._send(404, {"error": {"message": f"no route {self.path}"}})

        def do_POST(self):  # noqa: N802
            if self.path.rstrip("/") != "/v1/chat/completions":
                self._send(404, {"error": {"message": f"no route {self.path}"}})
                return
            try:
                req = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
                if req.get("model") not in (None, name):
                    self._send(404, {"error": {"message": f"model {req.get('model')!r} not served; {name!r} is"}})
                    return
                query = payload_query(req["messages"])
            except (ValueError, KeyError, TypeError) as err:
                self._send(400, {"error": {"message": f"bad request: {err}"}})
                return
            with lock:
                body = chat_completion(backend, query, req, name=name)
            self._send(200, body)

    return ThreadingHTTPServer((host, port), Handler)
