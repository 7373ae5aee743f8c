"""The optimizer's critic cost against the official Demo2Reward evaluation loop, on one real D_sub.

Usage:
    .venv/bin/python benchmarks/optimizer_cost.py [--demos outputs/demos/metaworld_box-close] [--steps 100]
        [--restarts 1] [--schedules doubling,fixed] [--env-episodes 0]

1. **The official loop, one candidate (the reference row), measured.** The official code scores a candidate
   with one full ``generate`` per clip (greedy, 5 new tokens), images re-encoded on every call, every clip of
   D_sub. It is run here on the initial instruction with the same tiny model: forwards (language-model
   passes), prefill tokens, vision-encoder images and wall time per candidate.
2. **The official loop over the run**: it scores the initial instruction in every restart and every proposal of
   every step on all clips. Its prefill tokens are counted exactly per candidate (each clip's measured prompt
   length with the candidate's instruction tokens in place of the initial one's); forwards, images and wall time
   are the measured per-candidate numbers times the candidates.
3. **This project with its defaults** (shared image prefix, caches sized from D_sub by ``fit_critic_caches``,
   racing, the score cache), once per race schedule: ``doubling`` (the default: checks after 1, 2, 4, 8, 16, 32,
   48 … clips, the history order), ``needed`` (a bound check once the candidate could first be stopped, the
   history order), ``doubling-incumbent`` (those checks in the incumbent's order: the default before
   2026-12-22) and ``fixed`` (every 16 clips, the incumbent's order). The runs see the same meta-critic replies:
   the first run records them by query and seed and the later ones replay them where the query is the same (it is
   whenever the accepted prompts are), so they pay no meta-critic time and the critic's numbers are compared on
   identical candidates.

The critic and the meta-critic are the tiny RANDOM-WEIGHT Qwen3-VL (built offline into a temporary folder):
its decisions mean nothing, its token and image counts are those of an 8B Qwen3-VL (64 tokens per 224 px
frame). A random model puts P("1") of nearly every clip on one side of 0.5, so every prompt would tie; the
decision threshold is the median P("1") of the initial prompt (read from the official loop's first generated
token; ``--threshold`` overrides). The demos come from ``d2r collect --task metaworld/box-close``. With
``--env-episodes N`` it also prints env frames/s with the critic camera rendered at every step vs on demand.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

import torchrl_d2r  # noqa: F401  (MUJOCO_GL)
from torchrl_d2r.critics import VLMSuccessDetector, generic_instruction
from torchrl_d2r.data import PrefixClipDataset, read_demo_episodes
from torchrl_d2r.data.lerobot_io import read_sidecar
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings
from torchrl_d2r.vlm import SamplingParams, TransformersVLM, build_tiny_qwen3_vl
from torchrl_d2r.vlm.base import VLMBackend
from torchrl_d2r.vlm.score_cache import score_key

#: name -> (race_schedule, race_first, race_order); race_chunk stays 16. "doubling" is the default (checks after
#: 1, 2, 4, ... clips, the history order); "needed" checks when the candidate could first be stopped;
#: "doubling-incumbent" the default before 2026-12-22; "fixed" the schedule before that.
SCHEDULES = {"needed": ("needed", 1, "history"), "doubling": ("doubling", 1, "history"),
             "doubling-incumbent": ("doubling", 1, "incumbent"), "fixed": ("doubling", 16, "incumbent")}
#: The random model's greedy answer is almost never exactly "0" or "1", so under the default ``official`` rule every
#: clip is an error and every prompt scores 0 (nothing is ever accepted or stopped early): decide by P("1").
RULE = "renormalize"


def official_candidate(critic: VLMSuccessDetector, d_sub, instruction: str) -> dict:
    """The official evaluation loop on one candidate: one greedy ``generate`` of 5 tokens per clip, the full
    prompt and every image each time (``critic.backend``: a plain in-process backend). Returns its counts, each
    clip's prompt length and P("1")."""
    vlm = critic.backend
    lengths, p1, forwards, images = [], [], 0, 0
    start, cpu = time.perf_counter(), time.process_time()
    with torch.inference_mode():
        for clip in tqdm(d_sub.split("optimize"), desc="official loop, one candidate", unit="clip", leave=False):
            query = critic.clip_query(d_sub.frames(clip), instruction, subsample=False)
            inputs = vlm._inputs([query])
            out = vlm.model.generate(**inputs, max_new_tokens=5, do_sample=False, output_scores=True,
                                     return_dict_in_generate=True)
            lengths.append(int(inputs["attention_mask"].sum()))
            forwards += len(out.scores)  # one language-model pass per generated token
            images += len(query.images)
            first = out.scores[0][0].float()
            p1.append(float(first[vlm._answer_ids].softmax(-1)[1]))
    return {"forwards": forwards, "prefill tokens": sum(lengths), "vision-encoder images": images,
            "wall (s)": time.perf_counter() - start, "CPU (s)": time.process_time() - cpu,
            "lengths": np.array(lengths), "p1": np.array(p1)}


def suffix_tokens(vlm: TransformersVLM, critic: VLMSuccessDetector, d_sub, instruction: str) -> int:
    """Tokens of the prompt after the clip's image prefix with ``instruction`` in the slot (the same for every
    clip; checked at the cut as the shared-prefix path checks it)."""
    from torchrl_d2r.vlm.prefix_scoring import SplitPrompt

    query = critic.clip_query(d_sub.frames(d_sub.split("optimize")[-1]), subsample=False)
    split = vlm._split(query)
    assert isinstance(split, SplitPrompt)
    text = split.suffix(instruction)
    whole = vlm.tokenizer.encode(split.prefix + text, add_special_tokens=False)
    ids = vlm.tokenizer.encode(text, add_special_tokens=False)
    if whole[-len(ids):] != ids:  # the BPE merge crosses the cut: count the whole prompt's tail instead
        return len(whole) - len(vlm.tokenizer.encode(split.prefix, add_special_tokens=False))
    return len(ids)


class Replay(VLMBackend):
    """Passes generation to ``backend`` and keeps every reply by (query, sampling); with ``replies`` from an
    earlier run it answers a query it has seen from there (the meta-critic's reply to the same query and seed
    is the same text), so a second run over the same trajectory pays no meta-critic time."""

    def __init__(self, backend: VLMBackend, replies: dict | None = None) -> None:
        super().__init__()
        self.backend, self.replies, self.replayed, self.cpu = backend, dict(replies or {}), 0, 0.0

    @property
    def name(self) -> str:
        return self.backend.name

    def _score(self, queries):
        return self.backend.score(queries)

    def _generate(self, queries, sampling):
        out = []
        for q in queries:
            key = (score_key(self.name, q), repr(sampling))
            if key in self.replies:
                self.replayed += 1
            else:
                cpu = time.process_time()
                self.replies[key] = self.backend.generate([q], sampling)[0]
                self.cpu += time.process_time() - cpu
            out.append(self.replies[key])
        self.stats.tokens_generated = self.backend.stats.tokens_generated
        return out


def oracle_clips(race: dict, labels: np.ndarray, lam: float) -> tuple[int, int]:
    """The fewest clips any order could have stopped this rejected candidate after: the fewest of its errors (found
    by the race) whose weight in the bound (1/N_neg a negative, λ/N_pos a positive) covers the slack
    1 + λ − incumbent objective; and the same rounded up to the race's next bound check."""
    from torchrl_d2r.optim.race import race_checkpoints

    n_neg, n_pos = int((~labels).sum()), int(labels.sum())
    weights = sorted((lam / n_pos if labels[i] else 1 / n_neg for i in race["wrong_clips"]), reverse=True)
    slack, k = 1 + lam - race["incumbent_objective"], 0
    while slack > 1e-12 and k < len(weights):
        slack -= weights[k]
        k += 1
    checks = race_checkpoints(len(labels))
    return k, next(c for c in checks if c >= k)


def project_run(model: Path, d_sub, task: str, out: Path, *, meta: Replay, race_schedule: str, race_first: int,
                race_order: str, steps: int, restarts: int, threshold: float, seed: int) -> dict:
    """One optimization with the project's defaults (and the given race schedule); the critic's counters."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        critic_vlm = TransformersVLM(model, device="cpu")  # the defaults: shared prefix, "auto" caches
    critic = VLMSuccessDetector(critic_vlm, threshold=threshold, answer_rule=RULE)
    settings = OptimizerSettings(steps=steps, restarts=restarts, seed=seed,
                                 sampling=SamplingParams(max_new_tokens=24, temperature=1.3, top_p=0.97, top_k=50))
    opt = Demo2RewardOptimizer(critic, [meta], d_sub, generic_instruction(task), out, settings=settings,
                               progress=True, race_first=race_first, race_order=race_order,
                               race_schedule=race_schedule)
    meta_before, meta_cpu = meta.stats.seconds, meta.cpu
    start, cpu = time.perf_counter(), time.process_time()
    result = opt.run()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    entries = [json.loads(x) for r in result.runs
               for x in (out / "runs" / r.run / "steps.jsonl").read_text().splitlines()]
    proposals = [e for e in entries if e["step"] > 0]
    rejected = [e["race"]["clips_scored"] for e in proposals if "race" in e]
    labels = np.array([c.label for c in d_sub.split("optimize")], bool)
    oracle = [oracle_clips(e["race"], labels, settings.lam) for e in proposals if "race" in e]
    found = [len(e["race"].get("wrong_clips", [])) for e in proposals if "race" in e]
    s = critic_vlm.stats
    return {"result": result, "candidates": [e["candidate"] or "" for e in proposals], "rejected": rejected,
            "oracle": oracle, "errors found": found,
            "prefill tokens": s.prefill_tokens, "vision-encoder images": s.vision_images,
            "clips scored": opt.clips_scored, "critic wall (s)": s.seconds,
            "optimizer wall (s)": wall, "meta-critic wall (s)": meta.stats.seconds - meta_before,
            "critic CPU (s)": cpu - (meta.cpu - meta_cpu),
            "cache sizes": opt.cache_sizes, "critic calls": s.calls}


def env_fps(task: str, frames: str, episodes: int, max_steps: int) -> float:
    """Frames/s of the env an episode-end VLM reward wraps (224 px critic camera, random actions)."""
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.frame_indices import subsample_indices

    # "episode_end": only the 5 frames the episode-end reward model reads (what make_reward_env asks for)
    steps = subsample_indices(max_steps + 1, 5) if frames == "episode_end" else frames
    env = make_env(task, critic_pixels=True, max_steps=max_steps, seed=0, critic_frames=steps)
    env.rollout(2)  # renderer start-up outside the timing
    start = time.perf_counter()
    for _ in range(episodes):
        env.rollout(max_steps)
    fps = episodes * max_steps / (time.perf_counter() - start)
    env.close()
    return fps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default="outputs/demos/metaworld_box-close")
    parser.add_argument("--num-demos", type=int, default=3)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--restarts", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--schedules", default="doubling,needed",
                        help="race schedules to run, comma-separated: doubling (the default: checks after 1, 2, "
                             "4, 8, 16, 32, ... clips, the history order), needed (a check when the candidate could "
                             "first be stopped, the history order), doubling-incumbent (the same checks, the "
                             "incumbent's order: the default before 2026-12-22), fixed (every 16)")
    parser.add_argument("--env-episodes", type=int, default=0, help="episodes per env-speed row (0: skip)")
    args = parser.parse_args()
    schedules = [x for x in args.schedules.split(",") if x]
    torch.set_num_threads(1)
    side = read_sidecar(args.demos)
    camera = side["critic_camera"]
    demos = read_demo_episodes(args.demos, cameras=[camera], episodes=list(range(args.num_demos)))
    d_sub = PrefixClipDataset(demos, camera=camera, num_demos=args.num_demos, num_test=0)
    task = side.get("instruction") or demos[0].task
    initial = generic_instruction(task)
    n_clips = len(d_sub.split("optimize"))
    with tempfile.TemporaryDirectory() as tmp:
        model = build_tiny_qwen3_vl(Path(tmp) / "tiny")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plain = TransformersVLM(model, device="cpu", shared_prefix=False, batch_size=1)
        probe = VLMSuccessDetector(plain, answer_rule=RULE)
        official = official_candidate(probe, d_sub, initial)
        threshold = float(np.median(official["p1"])) if args.threshold is None else args.threshold
        print(f"{d_sub}\ndecision threshold {threshold:.6f}; tiny RANDOM-WEIGHT model: decisions mean nothing")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            meta_vlm = TransformersVLM(model, device="cpu", vision_cache_size=0, prefix_cache_size=0)
        replies: dict = {}
        runs = {}
        for name in schedules:
            meta = Replay(meta_vlm, replies)
            schedule, first_check, order = SCHEDULES[name]
            runs[name] = project_run(model, d_sub, task, Path(tmp) / name, meta=meta, race_schedule=schedule,
                                     race_first=first_check, race_order=order, steps=args.steps, restarts=args.restarts,
                                     threshold=threshold, seed=args.seed)
            replies = meta.replies
            print(f"{name}: {meta.replayed} meta-critic replies replayed from an earlier run")
        # the official loop's prefill over the run: every clip's prompt with each candidate's instruction tokens
        base = suffix_tokens(plain, probe, d_sub, initial)
        prefix_sum = int(official["lengths"].sum()) - n_clips * base
        first = runs[schedules[0]]
        candidates = [initial] * args.restarts + first["candidates"]
        official_prefill = sum(prefix_sum + n_clips * suffix_tokens(plain, probe, d_sub, c)
                               for c in candidates)
    n = len(candidates)
    distinct = len({bytes(np.ascontiguousarray(f).data) for c in d_sub.split("optimize") for f in d_sub.frames(c)})
    print(f"\nofficial loop, per candidate (measured on the initial instruction, {n_clips} clips): "
          f"{official['forwards']} forwards, {official['prefill tokens']} prefill tokens, "
          f"{official['vision-encoder images']} vision-encoder images, {official['wall (s)']:.1f} s")
    print(f"run: {args.restarts} × {args.steps} steps; the official loop scores {n} candidates on every clip "
          f"({args.restarts} initial + {n - args.restarts} proposals); {distinct} distinct frames in D_sub")
    print(f"critic caches ({schedules[0]} run): {first['cache sizes']}")
    rows = [("prefill tokens", official_prefill, {k: r["prefill tokens"] for k, r in runs.items()}),
            ("vision-encoder images", official["vision-encoder images"] * n,
             {k: r["vision-encoder images"] for k, r in runs.items()}),
            ("clips scored", n_clips * n, {k: r["clips scored"] for k, r in runs.items()}),
            ("language-model forwards", official["forwards"] * n, {}),
            ("critic wall (s) *", official["wall (s)"] * n, {k: r["critic wall (s)"] for k, r in runs.items()}),
            ("critic CPU (s) *", official["CPU (s)"] * n, {k: r["critic CPU (s)"] for k, r in runs.items()})]
    header = f"{'':<26}{'official loop':>15}" + "".join(f"{k:>12}{'ratio':>8}" for k in runs)
    print("\n" + header)
    print(f"{'per candidate (ref.)':<26}{'':>15}" + "".join(f"{'':>20}" for _ in runs))
    for key, ref in (("  forwards", official["forwards"]), ("  prefill tokens", official["prefill tokens"]),
                     ("  vision-encoder images", official["vision-encoder images"]),
                     ("  wall (s)", official["wall (s)"]), ("  CPU (s)", official["CPU (s)"])):
        print(f"{key:<26}{ref:>15.1f}" if isinstance(ref, float) else f"{key:<26}{ref:>15d}")
    print(f"{'whole run':<26}")
    for key, ref, ours in rows:
        line = f"  {key:<24}" + (f"{ref:>15.1f}" if isinstance(ref, float) else f"{ref:>15d}")
        for k in runs:
            if k in ours:
                v = ours[k]
                line += (f"{v:>12.1f}" if isinstance(v, float) else f"{v:>12d}") + f"{ref / max(v, 1e-9):>7.1f}x"
            else:
                line += f"{'—':>12}{'':>8}"
        print(line)
    print("  * the official loop's times are its measured per-candidate time × the candidates; the project's CPU time "
          "is the run's process time less the meta-critic's")
    for k, r in runs.items():
        rej = r["rejected"]
        mean = f"{np.mean(rej):.1f}" if rej else "—"
        share = f"{np.mean(np.array(rej) <= 2):.0%}" if rej else "—"
        print(f"{k}: {len(rej)} candidates stopped by the race, {mean} clips each on average ({share} after ≤ 2 "
              f"clips); {r['critic calls']} critic calls; optimizer wall {r['optimizer wall (s)']:.1f} s, of "
              f"which meta-critic {r['meta-critic wall (s)']:.1f} s")
        if rej:
            errors = sum(r["errors found"]) / max(sum(rej), 1)
            best = np.mean([o[0] for o in r["oracle"]])
            best_checked = np.mean([o[1] for o in r["oracle"]])
            print(f"{k}: {errors:.0%} of the clips rejected candidates scored were their errors; an order that knew "
                  f"each candidate's errors would stop it after {best:.1f} clips on average ({best_checked:.1f} at "
                  "the doubling schedule's checks): no order can do better")
    accepted = {k: [x.accepted_steps for x in r["result"].runs] for k, r in runs.items()}
    same = len({json.dumps(a) for a in accepted.values()}) == 1 and len(
        {(r["result"].instruction, json.dumps(r["result"].confusion)) for r in runs.values()}) == 1
    print(f"accepted steps per run: {accepted}; same accepted prompts and result across schedules: {same}")

    if args.env_episodes > 0:
        task_name = side["task"]
        max_steps = int(side.get("max_steps", 100))
        every = env_fps(task_name, "all", args.env_episodes, max_steps)
        on_demand = env_fps(task_name, "episode_end", args.env_episodes, max_steps)
        print(f"\nenv frames/s, {task_name}, 224 px critic camera, episode-end reward, random actions:")
        print(f"{'render every step':<26}{every:>14.1f}\n{'render on demand':<26}{on_demand:>14.1f}"
              f"{on_demand / every:>8.1f}x")


if __name__ == "__main__":
    main()
