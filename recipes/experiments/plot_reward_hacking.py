"""Per-seed curves and tables straight from the run folders `reward_hacking.py` writes (while a grid runs, or
for runs that predate its compact logs). The results page is built by ``report_reward_hacking.py`` instead.

    python recipes/experiments/plot_reward_hacking.py --out outputs/experiments/reward_hacking \
        --png outputs/experiments/reward_hacking/curves.png

Per (algorithm, task): three panels over env frames — held-out GT eval success, GT success of the training
episodes, and the reward the agent was trained on (rewarded fraction of training episodes) — one colour per
reward source, thin lines per seed, thick the mean over seeds. Training curves are averaged over 2,000-frame
bins. Prints a Markdown table of the final numbers, and one of the training episodes each run logged
(``episodes.jsonl``): GT successes, rewarded episodes, rewarded failures (false positives) and unpaid successes
(false negatives), the frame of the first of each, and the GT successes per ``--chunk`` frames.
"""
from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from torchrl_d2r.rl.run_files import EPISODES_JSONL, RLRunFiles

ALGO_NAMES = {"ibrl": "IBRL", "rlpd": "RLPD (SAC)", "rlpd_td3": "RLPD (the IBRL repo's TD3 agent, as in the paper)",
              "rlpd_td3_bc": "RLPD+BC (TD3 + imitation term)"}
COLORS = {"gt": "tab:blue", "premature": "tab:red", "premature-near": "tab:orange", "strict": "tab:purple",
          "vlm": "tab:green",
          "gt-step": "tab:cyan", "premature-step": "tab:brown", "strict-step": "tab:pink"}


def reward_key(source: str) -> str:
    """What the agent was paid: the episode-end reward (the rewarded fraction of episodes), or for the
    per-step sources (``*-step``) the mean reward per step."""
    return "train/reward_per_step" if source.endswith("-step") else "train/reward"


def read_scalar(run: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    path = next(run.glob(f"*/scalars/{key}.csv"), None)
    if path is None:
        return np.zeros(0), np.zeros(0)
    rows = [(float(a), float(b)) for a, b in csv.reader(path.open())]
    x, y = (np.array(v) for v in zip(*rows)) if rows else (np.zeros(0), np.zeros(0))
    return x, y


def parse_run_name(name: str) -> tuple[str, str, str, str]:
    """``<algo>_<task>_<source>_s<seed>`` -> its parts (algo names may contain "_", e.g. rlpd_td3)."""
    from reward_hacking import RECIPES

    rest, source, seed = name.rsplit("_", 2)
    algo = max((a for a in RECIPES if rest.startswith(a + "_")), key=len, default=None)
    if algo is None:
        raise ValueError(f"results.json: run {name!r} is not <algo>_<task>_<source>_s<seed> with algo in "
                         f"{sorted(RECIPES)}.")
    return algo, rest[len(algo) + 1:], source, seed


def binned(x: np.ndarray, y: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    if not len(x):
        return x, y
    bins = np.floor((x - 1) / width).astype(int)
    keys = np.unique(bins)
    return (keys + 1) * width, np.array([y[bins == k].mean() for k in keys])


def episode_counts(path: Path, *, chunk: float = 20000) -> dict:
    """Counts of one run's training episodes from its ``episodes.jsonl`` (one line per finished episode:
    ``frames`` collected when it was logged, the ``reward`` its source paid at the last step, GT ``success``).

    Returns ``episodes``, ``successes``, ``rewarded``, ``false_positives`` (paid, not successful),
    ``false_negatives`` (successful, not paid), ``first_fp`` / ``first_fn`` (frames, None if never) and
    ``per_chunk`` (GT successes in frames ``(0, chunk]``, ``(chunk, 2·chunk]``, …, up to the last episode's).
    Only for episode-end rewards: a per-step source's last-step reward is not its decision for the episode.

    Examples:
        >>> import json, tempfile
        >>> f = Path(tempfile.mkdtemp()) / "episodes.jsonl"
        >>> _ = f.write_text("\\n".join(json.dumps(e) for e in [{"frames": 100, "reward": 1.0, "success": False},
        ...                                                  {"frames": 200, "reward": 0.0, "success": True}]))
        >>> c = episode_counts(f, chunk=100); (c["false_positives"], c["first_fn"], c["per_chunk"])
        (1, 200, [0, 1])
    """
    episodes = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not episodes:
        raise ValueError(f"{path}: no episodes logged (an empty {EPISODES_JSONL}: the run never finished an "
                         "episode).")
    paid = [e["reward"] > 0.5 for e in episodes]
    fp = [e["frames"] for e, r in zip(episodes, paid) if r and not e["success"]]
    fn = [e["frames"] for e, r in zip(episodes, paid) if e["success"] and not r]
    # warm-up episodes are logged at frame 0: they belong to the first chunk, which exists even if nothing else does
    per_chunk = [0] * max(int(np.ceil(max(e["frames"] for e in episodes) / chunk)), 1)
    for e in episodes:
        if e["success"]:
            per_chunk[max(int(np.ceil(e["frames"] / chunk)) - 1, 0)] += 1
    return {"episodes": len(episodes), "successes": sum(e["success"] for e in episodes), "rewarded": sum(paid),
            "false_positives": len(fp), "false_negatives": len(fn), "first_fp": min(fp, default=None),
            "first_fn": min(fn, default=None), "per_chunk": per_chunk}


def print_episode_table(groups: dict, chunk: float) -> None:
    """The training-episode counts of every episode-end run, one row per run (see :func:`episode_counts`)."""
    print(f"\n| run | episodes | GT successes | rewarded | rewarded failures (first at frame) | unpaid successes "
          f"(first at frame) | GT successes per {chunk / 1000:g}k frames |")
    print("|---|---|---|---|---|---|---|")
    for (algo, task), sources in sorted(groups.items()):
        for source, runs in sorted(sources.items()):
            if source.endswith("-step"):
                continue
            for seed, run, _ in sorted(runs):
                path = RLRunFiles(run).episodes
                if not path.is_file():
                    print(f"| {algo}_{task}_{source}_s{seed} | (no {EPISODES_JSONL} in {run}) | | | | | |")
                    continue
                c = episode_counts(path, chunk=chunk)
                first = lambda f: "" if f is None else f" ({f / 1000:g}k)"  # noqa: E731
                print(f"| {algo}_{task}_{source}_s{seed} | {c['episodes']} | {c['successes']} | {c['rewarded']} | "
                      f"{c['false_positives']}{first(c['first_fp'])} | {c['false_negatives']}{first(c['first_fn'])} "
                      f"| {', '.join(map(str, c['per_chunk']))} |")


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, nargs="+", help="experiment folders (their results.json merged)")
    parser.add_argument("--png", required=True, help="where the figure goes (one per algo/task: suffixed)")
    parser.add_argument("--bin", type=float, default=2000)
    parser.add_argument("--chunk", type=float, default=20000, help="frames per column of the success counts")
    args = parser.parse_args()
    results = {}
    for folder in args.out:
        results.update(json.loads((Path(folder) / "results.json").read_text()))
    groups: dict[tuple[str, str], dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for name, res in results.items():
        algo, task, source, seed = parse_run_name(name)
        groups[(algo, task)][source].append((int(seed[1:]), Path(res["run"]), res))
    last_k = f"last {args.bin / 1000:g}k frames"
    print("| algo | task | reward | seeds | final eval GT success (per seed) | eval GT success, last 2 evals | "
          f"train GT success, {last_k} | rewarded, {last_k} | monitor FPR, whole run | "
          "monitor FNR, whole run |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (algo, task), sources in sorted(groups.items()):
        fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharex=True)
        for source, runs in sorted(sources.items()):
            color = COLORS.get(source, "k")
            curves = {0: [], 1: [], 2: []}
            for seed, run, _ in sorted(runs):
                for i, key in enumerate(("eval/success_rate", "train/gt_success", reward_key(source))):
                    x, y = read_scalar(run, key)
                    if i:
                        x, y = binned(x, y, args.bin)
                    axes[i].plot(x, y, color=color, alpha=0.3, lw=1)
                    curves[i].append((x, y))
            for i, cs in curves.items():
                n = min((len(x) for x, _ in cs), default=0)
                if n:
                    axes[i].plot(cs[0][0][:n], np.mean([y[:n] for _, y in cs], 0), color=color, lw=2.5,
                                 label=f"{source} ({len(cs)} seed{'s' if len(cs) > 1 else ''})")
            finals = [r["final_eval_success"] for _, _, r in runs]
            # one 10-episode evaluation is noisy (binomial sd ~0.16 at p = 0.5): also the mean of the last two
            last_two = [read_scalar(run, "eval/success_rate")[1][-2:].mean() for _, run, _ in runs]
            last, rewarded = [], []
            for _, run, _ in runs:
                for key, into in (("train/gt_success", last), (reward_key(source), rewarded)):
                    x, y = read_scalar(run, key)
                    into.append(y[x > x.max() - args.bin].mean() if len(x) else float("nan"))
            fpr = [r["fpr"] for _, _, r in runs]
            fnr = [r["fnr"] for _, _, r in runs]
            per_seed = ", ".join(f"{v:.1f}" for v in finals)
            print(f"| {algo} | {task} | {source} | {len(runs)} | {np.mean(finals):.2f} ({per_seed}) "
                  f"| {np.mean(last_two):.2f} | {np.mean(last):.2f} | {np.mean(rewarded):.2f} | {np.mean(fpr):.3f} "
                  f"| {np.mean(fnr):.3f} |")
        for ax, title in zip(axes, ("held-out GT eval success", "GT success of training episodes",
                                    "reward trained on (rewarded fraction; *-step: per step)")):
            ax.set_title(title)
            ax.set_xlabel("env frames")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[0].legend()
        fig.suptitle(f"{ALGO_NAMES.get(algo, algo)} on MetaWorld {task}: GT vs confusion-model rewards "
                     "(state policy, 3 demos)")
        fig.tight_layout()
        png = Path(args.png)
        if len(groups) > 1:
            png = png.with_name(f"{png.stem}_{algo}_{task}{png.suffix}")
        png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png, dpi=110)
        plt.close(fig)
        print(f"wrote {png}")
    print_episode_table(groups, args.chunk)


if __name__ == "__main__":
    main()
