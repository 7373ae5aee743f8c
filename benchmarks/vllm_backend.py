"""The critic on D_sub: the in-process shared-prefix backend against a real vLLM server, same clips and instructions.

    bash scripts/vllm_server.sh MODEL 8011 -- --dtype float32      # in another shell (docs/vllm.md)
    .venv/bin/python benchmarks/vllm_backend.py --url http://127.0.0.1:8011/v1 --model MODEL \\
        [--demos outputs/demos/metaworld_box-close] [--task metaworld/box-close] [--candidates 5] \\
        [--from-run RUN] [--json out.json]

MODEL is the folder the server serves (on a CPU: ``d2r tiny-vlm --in-format --head-dim 64 --out MODEL``; its
RANDOM weights make the decisions meaningless, the token counts are a Qwen3-VL's). Each of ``--candidates``
instructions (the task's presets, then generic rewrites) is scored on every optimization clip by both backends,
one after the other, candidate by candidate. Per candidate it prints clips/s and the prefill tokens actually
computed: for the in-process backend its own count (the image prefix is computed once per clip, then only
the instruction and what follows it); for vLLM the prompt tokens minus its prefix-cache hits, from ``/metrics``.
It also prints vLLM's prefix-cache and multimodal-cache hit rates, and the ideal prefix-cache rate: every
token before the instruction (the prompt tokens minus what the in-process backend computes for a candidate
after the first). The decisions of both backends are compared clip by clip. Start the server fresh for a
first-candidate row that starts from an empty cache.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

GENERIC = ["Is the task finished in the last frame? Answer 1 if it is, 0 if it is not.",
           "Look only at the final frame: has the robot completed the task exactly as instructed?",
           "Decide whether the final frame shows the task completed; partial progress is a failure."]


def candidates(task: str, n: int) -> list[str]:
    """The task's preset instructions (initial first), then generic rewrites: ``n`` distinct ones."""
    from torchrl_d2r.critics.presets import list_presets

    presets = sorted((p for p in list_presets() if p.task == task), key=lambda p: not p.name.endswith("#initial"))
    out = list(dict.fromkeys([p.text for p in presets] + GENERIC))
    if len(out) < n:
        raise SystemExit(f"only {len(out)} instructions for {task}; ask for --candidates {len(out)} or fewer")
    return out[:n]


def run_candidates(run: Path, n: int) -> list[str]:
    """The first ``n`` distinct candidates of an optimization run (its runs' ``steps.jsonl``, run by run)."""
    seen: list[str] = []
    for steps in sorted(run.glob("runs/*/steps.jsonl")):
        for line in steps.read_text().splitlines():
            text = json.loads(line)["candidate"]
            if text and text not in seen:
                seen.append(text)
    if len(seen) < n:
        raise SystemExit(f"{run} holds {len(seen)} distinct candidates; ask for --candidates {len(seen)} or fewer")
    return seen[:n]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True, help="the vLLM server, http://127.0.0.1:PORT/v1")
    parser.add_argument("--model", required=True, help="the model folder that server serves")
    parser.add_argument("--demos", default=str(ROOT / "outputs" / "demos" / "metaworld_box-close"))
    parser.add_argument("--task", default="metaworld/box-close", help="the presets of this task come first")
    parser.add_argument("--candidates", type=int, default=5)
    parser.add_argument("--from-run", type=Path, default=None,
                        help="a `d2r optimize` run folder: score its candidates (every run's steps, in order, "
                             "distinct) instead of the presets")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    from torchrl_d2r.critics.success_detector import VLMSuccessDetector
    from torchrl_d2r.data.d_sub import load_d_sub
    from torchrl_d2r.optim.evaluate import evaluate_instruction
    from torchrl_d2r.vlm.openai_backend import OpenAIVLM
    from torchrl_d2r.vlm.transformers_backend import TransformersVLM
    from torchrl_d2r.vlm.vllm_metrics import cache_delta, read_metrics

    selection = load_d_sub(args.demos, progress=False)
    d_sub, clips = selection.d_sub, len(selection.d_sub.split("optimize"))
    instructions = (run_candidates(args.from_run, args.candidates) if args.from_run
                    else candidates(args.task, args.candidates))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        local = VLMSuccessDetector(TransformersVLM(args.model, device="cpu"))
    server = VLMSuccessDetector(OpenAIVLM(args.url))
    rows = []
    print(f"{clips} clips of {args.demos}; {len(instructions)} candidates; server {args.url}")
    totals = {"prompt": 0, "computed": 0, "local": 0}
    print("| candidate | backend | clips/s | prompt tokens | prefill computed | prefix-cache hits | ideal | "
          "image-cache hits | decisions differ |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, instruction in enumerate(instructions):
        before_stats = local.backend.stats.as_dict()
        t = time.perf_counter()
        ev_local = evaluate_instruction(local, d_sub, instruction)
        local_s = time.perf_counter() - t
        local_prefill = int(local.backend.stats.as_dict()["prefill_tokens"] - before_stats["prefill_tokens"])
        before = read_metrics(args.url)
        t = time.perf_counter()
        ev_server = evaluate_instruction(server, d_sub, instruction)
        server_s = time.perf_counter() - t
        delta = cache_delta(before, read_metrics(args.url))
        differ = int((ev_local.decisions != ev_server.decisions).sum())
        # what must be computed once the clip's prefix is cached: the instruction and the text after it
        ideal = 1 - local_prefill / delta.prompt_tokens if k > 0 and delta.prompt_tokens else None
        rows.append({"candidate": k, "clips": clips, "in_process": {"seconds": local_s, "prefill": local_prefill},
                     "vllm": {"seconds": server_s, "prompt_tokens": delta.prompt_tokens,
                              "computed": delta.computed_tokens, "prefix_hit_rate": delta.prefix_hit_rate,
                              "mm_queries": delta.mm_queries, "mm_hit_rate": delta.mm_hit_rate},
                     "ideal_prefix_hit_rate": ideal, "decisions_differ": differ,
                     "max_abs_p_difference": float(np.abs(ev_local.p_success - ev_server.p_success).max())})
        if k > 0:
            totals["prompt"] += delta.prompt_tokens
            totals["computed"] += delta.computed_tokens
            totals["local"] += local_prefill
        print(f"| {k} | in-process | {clips / local_s:.1f} | – | {local_prefill:,} | – | – | – | {differ} |")
        ideal_s = f"{ideal:.1%}" if ideal is not None else "–"
        print(f"| {k} | vLLM | {clips / server_s:.1f} | {delta.prompt_tokens:,} | {delta.computed_tokens:,} | "
              f"{delta.prefix_hit_rate:.1%} | {ideal_s} | {delta.mm_hit_rate:.1%} of {delta.mm_queries} | "
              f"{differ} |", flush=True)
    if totals["prompt"]:
        hit = 1 - totals["computed"] / totals["prompt"]
        ideal = 1 - totals["local"] / totals["prompt"]
        extra = (totals["computed"] - totals["local"]) / ((len(instructions) - 1) * clips)
        print(f"candidates after the first: prefix-cache hits {hit:.1%}, ideal {ideal:.1%} ({ideal - hit:.1%} "
              f"short: {extra:.1f} prefix tokens per clip recomputed)")
    if args.json:
        args.json.write_text(json.dumps({"url": args.url, "model": args.model, "demos": args.demos,
                                         "instructions": instructions, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
