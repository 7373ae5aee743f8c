"""Loopback OpenAI-compatible servers that misbehave on purpose, for testing server clients without vLLM.

The well-behaved server, :func:`torchrl_d2r.vlm.server.make_server` (``d2r serve``), stays in :mod:`torchrl_d2r.vlm`.
"""
from __future__ import annotations

from torchrl_d2r.vlm.server import send_json

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

__all__ = ["FaultServer", "NeverAnsweringServer", "logprob_answer"]


def logprob_answer(p1: float, answer: str | None = None) -> dict:
    """A chat completion as vLLM answers a one-token request with ``logprobs``: the greedy ``answer`` (default: the
    likelier digit) and the top logprobs P("1") = ``p1``, P("0") = 1 - ``p1``."""
    answer = answer if answer is not None else ("1" if p1 > 0.5 else "0")
    top = [{"token": "1", "logprob": math.log(p1)}, {"token": "0", "logprob": math.log(1 - p1)}]
    return {"choices": [{"message": {"content": answer},
                         "logprobs": {"content": [{"token": answer, "logprob": -0.1, "top_logprobs": top}]}}]}


class FaultServer:
    """A loopback OpenAI-compatible server that answers chat completions from a script, one behaviour per request
    (the fault-injecting double of a vLLM server, for testing a client's retries, timeouts and parsing).

    ``GET /v1/models`` lists ``fake-vlm``. Each ``POST /v1/chat/completions`` takes the next entry of ``script``
    (``"ok:0.9"`` once it is empty): ``ok:P`` a well-formed answer with P("1") = P; ``http:CODE`` an error status;
    ``sleep`` a good answer after 1.5 s; ``hang`` no answer until :meth:`close`; ``truncated`` a body cut off
    mid-JSON; ``drop`` the connection closed without an answer; ``no_choices``, ``no_logprobs``, ``empty``
    (malformed bodies); ``not01`` a wordy answer with no digit among the top tokens; ``answer2`` a non-binary answer
    with both digits in the top logprobs; ``empty_length`` no text, digits in the top, ``finish_reason`` "length";
    ``gen`` a meta-critic reply. It records every request body (``requests``) and ``Authorization`` header
    (``auth``); ``url`` is its ``/v1`` base URL.

    Args:
        script: the behaviours, in request order.
    """

    def __init__(self, script: list[str]):
        self.script = list(script)
        self.requests: list[dict] = []
        self.auth: list[str | None] = []
        self.released = threading.Event()  # ends the "hang" answers (at close)
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _json(self, code, body):
                send_json(self, code, body)

            def do_GET(self):  # noqa: N802
                self._json(200, {"data": [{"id": "fake-vlm"}]})

            def do_POST(self):  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                if not self.path.endswith("/chat/completions"):  # e.g. vLLM's /tokenize: a server without it
                    self._json(404, {"error": {"message": f"no route {self.path}"}})
                    return
                outer.requests.append(body)
                outer.auth.append(self.headers.get("Authorization"))
                kind = outer.script.pop(0) if outer.script else "ok:0.9"
                if kind.startswith("ok:"):
                    self._json(200, logprob_answer(float(kind[3:])))
                elif kind.startswith("http:"):
                    self._json(int(kind[5:]), {"error": {"message": "scripted"}})
                elif kind == "sleep":
                    time.sleep(1.5)
                    self._json(200, logprob_answer(0.9))
                elif kind == "hang":  # accepts the request and never answers (until the server closes)
                    outer.released.wait(60)
                elif kind == "truncated":  # the body is cut off mid-JSON
                    data = json.dumps(logprob_answer(0.9)).encode()[:25]
                    self.send_response(200)
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                elif kind == "no_choices":
                    self._json(200, {"choices": []})
                elif kind == "no_logprobs":
                    self._json(200, {"choices": [{"message": {"content": "1"}, "logprobs": None}]})
                elif kind == "not01":  # a wordy answer with no 0/1 among the top tokens
                    self._json(200, {"choices": [{"message": {"content": "Yes"}, "logprobs": {"content": [
                        {"token": "Yes", "logprob": -0.01, "top_logprobs": [{"token": "Yes", "logprob": -0.01}]}]}}]})
                elif kind == "one_dot":  # the content "1." whose first generated token is "1"
                    choice = logprob_answer(0.8)["choices"][0]
                    choice["message"]["content"] = "1."
                    self._json(200, {"choices": [choice]})
                elif kind == "answer2":  # a non-binary answer, but 0/1 present in the top logprobs
                    self._json(200, logprob_answer(0.3, answer="2"))
                elif kind == "empty_length":  # no text (vLLM with max_tokens=1 says "length"), digits in the top
                    choice = logprob_answer(0.7)["choices"][0]
                    choice["message"]["content"], choice["finish_reason"] = "", "length"
                    self._json(200, {"choices": [choice]})
                elif kind == "empty":
                    self._json(200, {"choices": [{"message": {"content": ""}, "logprobs": {"content": []}}]})
                elif kind == "drop":  # the connection closes without an answer
                    self.close_connection = True
                    self.connection.shutdown(2)
                elif kind == "gen":
                    self._json(200, {"choices": [{"message": {"content": "Reasoning: x\nFinal Instruction: y"}}]})

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def close(self):
        self.released.set()
        self.server.shutdown()
        self.server.server_close()


class NeverAnsweringServer:
    """An OpenAI-compatible server that lists a model and then never answers a chat completion: it accepts
    the request and holds it until :meth:`close` (like a stuck inference engine behind a live HTTP front end)."""

    def __init__(self) -> None:
        self.released = threading.Event()
        self.posts = 0
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_GET(self):  # noqa: N802
                send_json(self, 200, {"data": [{"id": "stuck-vlm"}]})

            def do_POST(self):  # noqa: N802
                if not self.path.endswith("/chat/completions"):
                    send_json(self, 404, {"error": {"message": f"no route {self.path}"}})
                    return
                outer.posts += 1
                outer.released.wait(120)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def close(self) -> None:
        self.released.set()
        self.server.shutdown()
        self.server.server_close()
