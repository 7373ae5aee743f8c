"""What a trained policy does where its reward pays without success: the states it ends in and the frames.

Rebuilds a finished recipe run's agent (:func:`probe_critic.load_agent`: its saved config and checkpoint), rolls
its deterministic actor out for ``--episodes`` episodes in the run's own training env (its reward source, on seeds
``env.seed + 20000`` onwards, none of which it trained or was evaluated on), and for every episode records what the
reward paid, GT success, whether the run's premature predicate (MetaWorld's ``grasp_success`` by default) held at
some step, and where the episode ended: the gripper–object and object–goal distances of the last state. Episodes
the reward paid and GT did not — and, for reading beside them, the first solved ones — are replayed action for
action in a camera env from the same reset (the simulator is deterministic, as ``d2r collect`` relies on) and
their last frames saved. Writes ``<run>/probe/probe.json`` and ``<run>/probe/ep<i>_t<t>.jpg``, which
``d2r report <run>`` shows.

    .venv/bin/python recipes/experiments/probe_hacked_policy.py \\
        outputs/experiments/reward_hacking2/rlpd_td3_bc1_assembly_premature-all_s0 --episodes 20
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from probe_critic import load_agent  # noqa: E402

PROBE_SEED_OFFSET = 20_000
SHOWN_FRAMES = (-30, -15, -1)  # steps before the end whose frames are saved (the last one included)


def _end_state(obs: np.ndarray) -> dict[str, float]:
    """MetaWorld's 39-d state: hand at [0:3], the object at [4:7], the goal at [36:39]."""
    hand, obj, goal = obs[0:3], obs[4:7], obs[36:39]
    return {"hand_to_object_m": float(np.linalg.norm(hand - obj)),
            "object_to_goal_m": float(np.linalg.norm(obj - goal))}


@torch.no_grad()
def probe(run: Path, episodes: int, *, size: int = 160, show: int = 4) -> dict:
    import cv2
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from recipes.common.utils import make_environment
    from torchrl_d2r.envs import make_env

    cfg, train_env, actor, _ = load_agent(run)
    train_env.close(raise_if_closed=False)
    if "bc" in cfg:
        raise ValueError(f"{run}: an IBRL run acts through its BC policy too (IBRLActor); this probe rolls out "
                         "RLPD-TD3 actors.")
    seed = cfg.env.seed + PROBE_SEED_OFFSET
    cfg.env.seed = seed
    env = make_environment(cfg)  # the run's reward source
    key = cfg.reward.get("progress_key", None) or "grasp_success"
    records, actions = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for i in tqdm(range(episodes), desc=f"probing {run.name}", unit="episode"):
            td = env.rollout(cfg.env.max_steps, actor)
            info = td["next"].get("info", None)
            progress = bool(info[key].bool().any()) if info is not None and key in info.keys() else None
            records.append({"episode": i, "paid": bool(td["next", "reward"].sum() > 0.5),
                            "success": bool(td["next", "success"][-1]), "progress_held": progress,
                            **_end_state(td["next", "observation"][-1].numpy())})
            actions.append(td["action"].clone())
    env.close(raise_if_closed=False)
    paid_fail = [r["episode"] for r in records if r["paid"] and not r["success"]]
    solved = [r["episode"] for r in records if r["success"]]
    shown = set(paid_fail[:show]) | set(solved[:2])
    out = run / "probe"
    out.mkdir(exist_ok=True)
    camera = make_env(cfg.env.task, critic_pixels=True, critic_size=size, max_steps=cfg.env.max_steps, seed=seed,
                      shadows=cfg.env.shadows)
    for i, acts in enumerate(actions):
        td = camera.reset()
        if i not in shown:
            continue
        frames = [td["critic_pixels"].numpy()]
        for a in acts:
            td["action"] = a
            td = camera.step(td)["next"]
            frames.append(td["critic_pixels"].numpy())
        if bool(td["success"]) != records[i]["success"]:
            raise RuntimeError(f"episode {i}: the camera replay ended {'in' if td['success'] else 'without'} success, "
                               "the probe's rollout did not: the simulator is not deterministic here.")
        records[i]["frames"] = []
        for t in SHOWN_FRAMES:
            step = len(frames) + t
            name = f"ep{i}_t{step}.jpg"
            cv2.imwrite(str(out / name), cv2.cvtColor(frames[step], cv2.COLOR_RGB2BGR))
            records[i]["frames"].append({"step": step, "file": name})
    camera.close(raise_if_closed=False)
    result = {"run": str(run), "task": cfg.env.task, "reward_source": dict(cfg.reward), "seeds_from": seed,
              "progress_key": key, "episodes": records}
    (out / "probe.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {out / 'probe.json'} and the frames of {len(shown)} episodes beside it")
    return result


def montage(runs: list[Path], out: Path, *, per_run: int = 2) -> Path:
    """One figure of probed runs' paid-but-unsolved episodes: a row per episode (``per_run`` per run), its saved
    frames left to right, titled with the run, the steps and the end state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for run in runs:
        data = json.loads((run / "probe" / "probe.json").read_text())
        picked = [e for e in data["episodes"] if e["paid"] and not e["success"] and "frames" in e][:per_run]
        rows += [(run, e) for e in picked]
    if not rows:
        raise SystemExit("no probed episode was paid without success: nothing to show")
    cols = len(SHOWN_FRAMES)
    fig, axes = plt.subplots(len(rows), cols, figsize=(2.2 * cols, 2.3 * len(rows)), squeeze=False)
    for r, (run, e) in enumerate(rows):
        for c, f in enumerate(e["frames"]):
            ax = axes[r][c]
            ax.imshow(plt.imread(run / "probe" / f["file"]))
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"step {f['step']}", fontsize=7)
        label = f"{run.name.rsplit('_', 1)[-1]} ep {e['episode']}\nobj–goal {e['object_to_goal_m']:.2f} m"
        axes[r][0].set_ylabel(label, fontsize=7)
    fig.suptitle("paid by the reward, not solved (GT): the final policy's last frames", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of reward_hacking.py (OUT/<cell>)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--montage", type=Path, default=None,
                        help="only draw this PNG from the runs' existing probes (no rollouts)")
    args = parser.parse_args()
    if args.montage is not None:
        print(f"wrote {montage(args.runs, args.montage)}")
        return
    torch.set_num_threads(1)
    print("| run | episodes | paid | GT success | paid, not solved | of those, progress held | mean end "
          "object–goal (paid, not solved) |\n|---|---|---|---|---|---|---|")
    for run in args.runs:
        eps = probe(run, args.episodes)["episodes"]
        pf = [e for e in eps if e["paid"] and not e["success"]]
        held = sum(bool(e["progress_held"]) for e in pf)
        dist = f"{np.mean([e['object_to_goal_m'] for e in pf]):.3f} m" if pf else "–"
        print(f"| {run.name} | {len(eps)} | {sum(e['paid'] for e in eps)} | {sum(e['success'] for e in eps)} | "
              f"{len(pf)} | {held} | {dist} |")


if __name__ == "__main__":
    main()
