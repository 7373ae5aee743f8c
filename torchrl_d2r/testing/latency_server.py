"""A loopback stand-in for a batching inference server, and the seeded doubles it serves (never presented as VLMs).

:class:`LatencySlotServer` answers OpenAI chat completions like a batching engine seen from outside: it has a
fixed number of slots (sequences it runs at once, vLLM's ``--max-num-seqs``), a request waits for a free slot
and then holds it for a fixed latency, and what it answers comes from an in-process double. It records every
slot change, so a benchmark can report how full the batch was (``GET /stats``; ``POST /reset`` forgets). Timings
are wall-clock sleeps, so it measures how well a client keeps the slots busy, not any model's speed.

Run as a script it serves the keyword-threshold critic and a seeded meta-critic in its own process (so its Python
work does not share the client's interpreter lock), and prints ``serving on URL``::

    python -m torchrl_d2r.testing.latency_server --slots 8 --latency 0.02 --generate-latency 0.05
"""
from __future__ import annotations

import json
import threading
import time
from collections.abc import Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from torchrl_d2r.testing.doubles import KeywordThresholdCritic, progress_demos
from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, VLMBackend
from torchrl_d2r.vlm.server import chat_completion, payload_query, send_json

__all__ = ["ConcurrentKeywordCritic", "LatencySlotServer", "SeededMetaCritic", "distinct_progress_demos",
           "occupancy_of", "reset"]


class ConcurrentKeywordCritic(KeywordThresholdCritic):
    """The keyword-threshold critic double (``doubles.KeywordThresholdCritic``), declared safe for calls from several
    threads at once (it keeps no state but an append-only list), so parallel optimization runs may share it."""

    concurrent_calls = True

    @property
    def name(self) -> str:
        return "concurrent keyword-threshold critic (test double)"


class SeededMetaCritic(VLMBackend):
    """A meta-critic double whose reply depends only on the request's sampling seed: proposal
    ``proposals[default_rng(seed).integers(len(proposals))]`` as a well-formed reply. The optimizer derives each
    step's seed from (seed, meta model, restart, step), so a run gets the same proposals whichever runs go
    before it or beside it — the property a real sampler with a seed has, and that a list answered in call order
    (``doubles.ListMetaCritic``) lacks.

    Args:
        proposals: the instructions it proposes.

    Keyword Args:
        name: its name.
        delay: seconds each reply takes (so parallel runs really overlap in a test).
        fail_after: raise ``KeyboardInterrupt`` once this many replies were given in all (a process killed mid-run).
    """

    concurrent_calls = True

    def __init__(self, proposals: Sequence[str], *, name: str = "seeded meta-critic (test double)",
                 delay: float = 0.0, fail_after: int | None = None) -> None:
        super().__init__()
        self.proposals = list(proposals)
        self._name = name
        self.delay = float(delay)
        self.fail_after = fail_after
        self.replies = 0
        self.in_flight = 0
        self.max_in_flight = 0  # generate calls that overlapped in time (threads)
        self._lock = threading.Lock()

    @property
    def name(self) -> str:
        return self._name

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        raise NotImplementedError("SeededMetaCritic only generates")

    def _reply(self, sampling: SamplingParams) -> str:
        if sampling.seed is None:
            raise ValueError("SeededMetaCritic: a request without a seed has no reproducible reply.")
        with self._lock:
            if self.fail_after is not None and self.replies >= self.fail_after:
                raise KeyboardInterrupt("scripted kill")
            self.replies += 1
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            time.sleep(self.delay)
        finally:
            with self._lock:
                self.in_flight -= 1
        p = self.proposals[int(np.random.default_rng(sampling.seed).integers(len(self.proposals)))]
        return f"Reasoning: try this.\nFinal Instruction: {p}"

    def _generate_counted(self, queries: Sequence[Query], sampling: SamplingParams) -> tuple[list[str], int]:
        texts = [self._reply(sampling) for _ in queries]
        tokens = sum(len(t.split()) for t in texts)  # whitespace words stand in for tokens
        self._add(tokens_generated=tokens)
        return texts, tokens

    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        return self._generate_counted(queries, sampling)[0]


def distinct_progress_demos(n: int = 3, T: int = 20, success_from: float = 0.7, size: int = 8):
    """Like ``doubles.progress_demos`` (brightness = task progress, success from 0.7), but each demo's frames differ
    from the others' by a few pixels, so every clip is a distinct request (a score cache cannot merge demos)."""
    demos = progress_demos(n, T=T, success_from=success_from, size=size)
    for e, demo in enumerate(demos):
        frames = demo.images["cam"]
        frames[:, 0, : e + 1, 0] ^= 1  # the demo's index in its first row: brightness moves by < 1e-3
    return demos


class LatencySlotServer:
    """An OpenAI-compatible loopback server with ``slots`` concurrent slots and a fixed latency per request.

    Scoring requests (one token with logprobs) are answered by ``critic`` after ``latency`` seconds in a slot,
    generation requests by ``meta`` after ``generate_latency`` seconds. Requests beyond ``slots`` wait for one,
    as in a batching engine whose batch is full. :meth:`occupancy` reports the time-weighted mean of busy slots
    over the busy period (first request in to last one out).

    Args:
        critic: the in-process double that scores.
        meta: the in-process double that generates (default: ``critic``).

    Keyword Args:
        slots: requests served at once.
        latency: seconds a scoring request holds its slot.
        generate_latency: seconds a generation request holds its slot.
        model: the served model name.

    Examples:
        >>> srv = LatencySlotServer(ConcurrentKeywordCritic(), SeededMetaCritic(["x"]), slots=8)  # doctest: +SKIP
        >>> vlm = OpenAIVLM(srv.url, concurrency=8); ...; srv.occupancy()["mean_busy_slots"]  # doctest: +SKIP
    """

    def __init__(self, critic: VLMBackend, meta: VLMBackend | None = None, *, slots: int = 8, latency: float = 0.02,
                 generate_latency: float = 0.05, model: str = "latency-slot-server") -> None:
        self.critic, self.meta = critic, meta or critic
        self.slots, self.latency, self.generate_latency = int(slots), float(latency), float(generate_latency)
        self.model = model
        self._slots = threading.Semaphore(self.slots)
        self._lock = threading.Lock()
        self.reset()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"  # keep-alive: the client reuses its connections, like with vLLM
            # the headers and the body go out in two writes: with Nagle's algorithm the body would wait for the
            # client's delayed ACK (~40 ms on Linux), a latency no real server adds
            disable_nagle_algorithm = True

            def log_message(self, *a):
                pass

            def _json(self, code: int, body: dict) -> None:
                send_json(self, code, body)

            def do_GET(self):  # noqa: N802
                if self.path.rstrip("/") == "/stats":
                    self._json(200, outer.occupancy())
                else:
                    self._json(200, {"object": "list", "data": [{"id": outer.model, "object": "model"}]})

            def do_POST(self):  # noqa: N802
                req = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))) or b"{}")
                if self.path.rstrip("/") == "/reset":  # optional new latencies in the body
                    outer.latency = float(req.get("latency", outer.latency))
                    outer.generate_latency = float(req.get("generate_latency", outer.generate_latency))
                    outer.reset()
                    self._json(200, {})
                elif not self.path.rstrip("/").endswith("/chat/completions"):  # e.g. /tokenize: not served
                    self._json(404, {"error": {"message": f"no route {self.path}"}})
                else:
                    self._json(200, outer._answer(req))

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def reset(self) -> None:
        """Forgets the recorded requests and slot changes (between two measured phases)."""
        with self._lock:
            self.events: list[tuple[float, int]] = []  # (time, busy slots after the change)
            self.busy = 0
            self.in_flight = 0  # requests received and not answered (busy or waiting for a slot)
            self.max_in_flight = 0
            self.generating = 0
            self.max_generating = 0  # generation requests in flight at once
            self.requests = {"score": 0, "generate": 0}

    def _answer(self, req: dict) -> dict:
        scoring = int(req.get("max_tokens") or 16) == 1 and bool(req.get("logprobs"))
        kind = "score" if scoring else "generate"
        query = payload_query(req["messages"])
        with self._lock:
            self.requests[kind] += 1
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
            if not scoring:
                self.generating += 1
                self.max_generating = max(self.max_generating, self.generating)
        try:
            with self._slots:
                with self._lock:
                    self.busy += 1
                    self.events.append((time.perf_counter(), self.busy))
                try:
                    time.sleep(self.latency if scoring else self.generate_latency)
                    return chat_completion(self.critic if scoring else self.meta, query, req, name=self.model)
                finally:
                    with self._lock:
                        self.busy -= 1
                        self.events.append((time.perf_counter(), self.busy))
        finally:
            with self._lock:
                self.in_flight -= 1
                self.generating -= int(not scoring)

    def occupancy(self) -> dict:
        """``mean_busy_slots`` (time-weighted, over the busy period), ``fraction`` of the slots, the ``seconds`` of
        that period, ``max_in_flight`` requests at once (busy or waiting) and the request counts."""
        with self._lock:
            events = list(self.events)
            out = {"max_in_flight": self.max_in_flight, "max_generating": self.max_generating, **self.requests}
        if len(events) < 2:
            return {"mean_busy_slots": 0.0, "fraction": 0.0, "seconds": 0.0, **out}
        t = np.array([e[0] for e in events])
        busy = np.array([e[1] for e in events], float)
        seconds = float(t[-1] - t[0])
        mean = float((busy[:-1] * np.diff(t)).sum() / seconds) if seconds > 0 else 0.0
        return {"mean_busy_slots": mean, "fraction": mean / self.slots, "seconds": seconds, **out}

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def occupancy_of(url: str) -> dict:
    """:meth:`LatencySlotServer.occupancy` of a server in another process (``url`` ends in ``/v1``)."""
    import httpx

    return httpx.get(url.rsplit("/v1", 1)[0] + "/stats").json()


def reset(url: str, **latencies: float) -> None:
    """:meth:`LatencySlotServer.reset` of a server in another process; ``latency=`` / ``generate_latency=`` set
    new latencies."""
    import httpx

    httpx.post(url.rsplit("/v1", 1)[0] + "/reset", json=latencies)


if __name__ == "__main__":
    import argparse
    import sys

    ap = argparse.ArgumentParser(description="a loopback batching-server stand-in (see the module docstring)")
    ap.add_argument("--slots", type=int, default=8)
    ap.add_argument("--latency", type=float, default=0.02)
    ap.add_argument("--generate-latency", type=float, default=0.05)
    ap.add_argument("--proposals", nargs="+", default=["Is the lid closed?"],
                    help="the seeded meta-critic's instructions")
    a = ap.parse_args()
    srv = LatencySlotServer(ConcurrentKeywordCritic(), SeededMetaCritic(a.proposals), slots=a.slots,
                            latency=a.latency, generate_latency=a.generate_latency)
    print(f"serving on {srv.url}", flush=True)
    try:
        srv.thread.join()
    except KeyboardInterrupt:
        srv.close()
    sys.exit(0)
