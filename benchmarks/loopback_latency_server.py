"""A benchmark utility, not a VLM: an OpenAI-compatible loopback server with a fixed latency per request and a
fixed number of concurrent slots, like a batching inference server whose batch holds ``slots`` requests.

It answers every chat completion after ``latency`` seconds of holding one of ``slots`` slots (requests beyond
that queue), with a deterministic P("1") taken from a hash of the request's images, and counts how busy its
slots were. Only ever bound to 127.0.0.1.
"""
from __future__ import annotations

from torchrl_d2r.vlm.server import send_json

import hashlib
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

__all__ = ["LatencyServer"]


class LatencyServer:
    """Serves ``/v1/models`` and ``/v1/chat/completions`` on loopback; ``url`` is its API root.

    Args:
        latency: seconds each request holds its slot.
        slots: requests served at once.
    """

    def __init__(self, latency: float = 0.5, slots: int = 4) -> None:
        self.latency, self.slots = float(latency), int(slots)
        self._sem = threading.BoundedSemaphore(self.slots)
        self._lock = threading.Lock()
        self.requests = 0
        self.busy_seconds = 0.0  # slot-seconds spent serving
        self.max_in_flight, self._in_flight = 0, 0
        self._t0 = time.perf_counter()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _json(self, body: dict) -> None:
                send_json(self, 200, body)

            def do_GET(self):  # noqa: N802
                self._json({"data": [{"id": "latency-test-server"}]})

            def do_POST(self):  # noqa: N802
                body = self.rfile.read(int(self.headers["Content-Length"]))
                p1 = int.from_bytes(hashlib.sha256(body).digest()[:4], "big") / 2**32 * 0.98 + 0.01
                with outer._sem:
                    with outer._lock:
                        outer._in_flight += 1
                        outer.max_in_flight = max(outer.max_in_flight, outer._in_flight)
                    time.sleep(outer.latency)
                    with outer._lock:
                        outer._in_flight -= 1
                        outer.requests += 1
                        outer.busy_seconds += outer.latency
                answer = "1" if p1 > 0.5 else "0"
                top = [{"token": "1", "logprob": math.log(p1)}, {"token": "0", "logprob": math.log(1 - p1)}]
                self._json({"choices": [{"message": {"content": answer}, "finish_reason": "length",
                                         "logprobs": {"content": [{"token": answer, "logprob": -0.1,
                                                                   "top_logprobs": top}]}}]})

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def reset_counts(self) -> None:
        with self._lock:
            self.requests, self.busy_seconds, self.max_in_flight = 0, 0.0, self._in_flight
            self._t0 = time.perf_counter()

    def occupancy(self) -> float:
        """Mean fraction of the slots busy since the last :meth:`reset_counts`."""
        wall = time.perf_counter() - self._t0
        return self.busy_seconds / (wall * self.slots) if wall > 0 else 0.0

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
