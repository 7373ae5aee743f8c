"""Optimization runs one after another vs. in parallel against a batching server (issue 20 §1's benchmark).

Usage:
    .venv/bin/python benchmarks/parallel_runs.py [--runs 4] [--steps 8] [--slots 8] [--latency 0.05]

The server is :mod:`torchrl_d2r.testing.latency_server`'s :class:`LatencySlotServer`, in its own process on the loopback
interface: ``--slots`` requests at once (a batching engine's batch), each holding its slot for a fixed latency
(``--latency`` for a scoring request, ``--generate-latency`` for a meta-critic reply), the answers from
in-process doubles (the keyword-threshold critic and a meta-critic whose reply depends only on the request's
seed). No model runs: the wall times measure how well the client keeps the server's slots busy, which is what
parallel runs change.

One client (``OpenAIVLM``, ``--concurrency`` requests in flight, default = slots) serves as critic and
meta-critic, as ``d2r optimize --critic URL --meta URL`` does with one server. The same ``--runs`` restarts of
``--steps`` steps run with ``parallel_runs=1``, then ``parallel_runs=--runs``, in fresh run directories; then
both again without any latency (the client's and the server's own CPU time: the floor under the first rows).
Each phase runs ``--repeat`` times and the fastest is printed: wall time, the server's mean busy slots over its
busy period (and as a share of the slots), the requests, the most in flight at once, and whether every phase
wrote the same steps.jsonl (wall times aside) and best.json.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


from torchrl_d2r.testing.latency_server import distinct_progress_demos, occupancy_of, reset  # noqa: E402

from torchrl_d2r.critics import VLMSuccessDetector  # noqa: E402
from torchrl_d2r.data import PrefixClipDataset  # noqa: E402
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings  # noqa: E402
from torchrl_d2r.vlm import OpenAIVLM  # noqa: E402

VAGUE = "Evaluate the behavior of this simulated robot."
# 24 proposals with 0-3 of the keyword critic's words (0.3 + 0.2 per word: two match the labels), so most steps
# bring a candidate the runs have not scored yet
TEMPLATES = ("Say 1 only if the {}.", "Is the {}?", "Check whether the {}.", "Answer 1 when the {}.")
PROPOSALS = [t.format(x) for t in TEMPLATES
             for x in ("lid is closed", "lid is fully closed", "box lid is on", "lid is never open", "robot is done",
                       "task is over")]
SECONDS = re.compile(r'"seconds": [0-9.e+-]+')


def files(run_dir: Path) -> dict[str, str]:
    out = {str(p.relative_to(run_dir)): SECONDS.sub('"seconds": T', p.read_text())
           for p in sorted(run_dir.glob("runs/*/steps.jsonl"))}
    out["best.json"] = (run_dir / "best.json").read_text()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=4, help="restarts of one meta-critic (default 4)")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--slots", type=int, default=8, help="requests the server runs at once (default 8)")
    ap.add_argument("--concurrency", type=int, default=None, help="client requests in flight (default: --slots)")
    ap.add_argument("--latency", type=float, default=0.05, help="seconds per scoring request (default 0.05)")
    ap.add_argument("--generate-latency", type=float, default=0.5,
                    help="seconds per meta-critic reply (default 0.5: a reply is hundreds of tokens, by far the "
                         "slowest request; on vLLM it takes seconds)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="times each phase runs; the fastest is reported (a shared machine's load only adds time)")
    ap.add_argument("--demos", type=int, default=4, help="synthetic demos: all but one optimize, one is held out")
    ap.add_argument("--no-floor", dest="floor", action="store_false",
                    help="skip the two phases without latency (the client's and server's own CPU time)")
    args = ap.parse_args()
    concurrency = args.concurrency or args.slots

    # the server in its own process, as a real one: its Python work does not take the client's interpreter lock
    proc = subprocess.Popen([sys.executable, "-m", "torchrl_d2r.testing.latency_server", "--slots", str(args.slots),
                             "--latency", str(args.latency),
                             "--generate-latency", str(args.generate_latency), "--proposals", *PROPOSALS],
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "serving on" not in line:
        proc.kill()
        sys.exit(f"the latency server did not start: {line!r}")
    url = line.split(" on ", 1)[1].strip()
    d_sub = PrefixClipDataset(distinct_progress_demos(args.demos), camera="cam", num_demos=args.demos - 1,
                              num_test=1)
    print(d_sub)
    print(f"load average at the start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"server: {args.slots} slots, {1000 * args.latency:g} ms per scoring request, "
          f"{1000 * args.generate_latency:g} ms per meta-critic reply; client concurrency {concurrency}; "
          f"{args.runs} runs x {args.steps} steps")
    rows, logs = [], {}
    # the same runs with no latency at all: what the client and the server spend on their own work (CPU) — the
    # floor under the wall times above it
    phases = [(n, args.latency, args.generate_latency) for n in (1, args.runs)]
    phases += [(n, 0.0, 0.0) for n in (1, args.runs)] if args.floor else []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i, (n, latency, generate_latency) in enumerate(phases):
                best = None
                for k in range(args.repeat):
                    reset(url, latency=latency, generate_latency=generate_latency)
                    vlm = OpenAIVLM(url, concurrency=concurrency)
                    critic = VLMSuccessDetector(vlm, image_size=8)
                    settings = OptimizerSettings(steps=args.steps, restarts=args.runs, reference="random")
                    out = Path(tmp) / f"phase{i}_{k}"  # a fresh run directory (and score cache) every time
                    opt = Demo2RewardOptimizer(critic, [vlm], d_sub, VAGUE, out, settings=settings, progress=False,
                                               parallel_runs=n)
                    start = time.perf_counter()
                    result = opt.run()
                    wall = time.perf_counter() - start
                    occ = occupancy_of(url)
                    vlm.close()
                    logs[(i, k)] = files(out)
                    if best is None or wall < best[3]:
                        best = (n, latency, generate_latency, wall, occ, result.objective)
                rows.append(best)
    finally:
        proc.terminate()
        proc.wait(timeout=20)

    print()
    print(f"{'parallel runs':>14} {'latency (ms)':>13} {'wall (s)':>9} {'mean busy slots':>16} {'occupancy':>10} "
          f"{'score req':>10} {'meta req':>9} {'max in flight':>14} {'speed-up':>9}")
    for i, (n, latency, generate_latency, wall, occ, _) in enumerate(rows):
        base = rows[i - i % 2][3]  # the sequential row of the same latencies
        lat = f"{1000 * latency:g}/{1000 * generate_latency:g}"
        print(f"{n:>14} {lat:>13} {wall:>9.2f} {occ['mean_busy_slots']:>16.2f} {100 * occ['fraction']:>9.1f}% "
              f"{occ['score']:>10} {occ['generate']:>9} {occ['max_in_flight']:>14} {base / wall:>8.2f}x")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}; each row: the fastest of {args.repeat}")
    same = all(log == logs[(0, 0)] for log in logs.values())
    print(f"\nsame steps.jsonl (wall times aside) and best.json in every phase: {same}; "
          f"best objective {rows[0][5]:.4f}")
    if not same:
        sys.exit("the parallel runs wrote other files than the sequential ones")


if __name__ == "__main__":
    main()
