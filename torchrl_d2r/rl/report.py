"""``d2r report`` on an RL run: what the reward paid that ground truth did not.

A recipe run (``recipes/ibrl``, ``recipes/rlpd``, ``recipes/bc``) leaves ``summary.json`` (the reward-hacking
monitor's rates), ``episodes.jsonl`` (each training episode's reward and GT success) and its logger's scalars.
:func:`build_rl_report` turns them into one static page: the paid and the truly solved fractions of the training
episodes per 1k frames, the held-out GT success curve, the monitor's rates, and the training episodes the reward
paid without success. When the run has been probed (``recipes/experiments/probe_hacked_policy.py``:
``<run>/probe/probe.json`` and the last frames of the paid-but-failed rollouts of its final policy), the page shows
those episodes' end states and frames; otherwise it says how to get them.
"""
from __future__ import annotations

import html
import json
import os
from pathlib import Path

import numpy as np

from torchrl_d2r.rl.run_files import EPISODES_JSONL, SUMMARY_JSON, RLRunFiles
from torchrl_d2r.run_files import page_assets

__all__ = ["find_rl_run", "build_rl_report"]


def find_rl_run(path: str | Path) -> Path | None:
    """The recipe run folder at or below ``path`` (the one holding ``summary.json`` and ``episodes.jsonl``), or
    ``None``; a grid cell folder (``OUT/<cell>/``) holds one."""
    path = Path(path)
    for candidate in (path, *sorted(p for p in path.glob("*") if p.is_dir())):
        if RLRunFiles(candidate).is_run():
            return candidate
    return None


def _curve(run: Path, key: str) -> list[tuple[int, float]]:
    path = next(run.glob(f"*/scalars/{key}.csv"), None) or next(run.glob(f"scalars/{key}.csv"), None)
    if path is None:
        return []
    rows = [line.split(",") for line in path.read_text().splitlines() if line.strip()]
    return [(int(float(a)), float(b)) for a, b in rows]


def _plot(episodes: list[dict], evals: list[tuple[int, float]], path: Path, *, bin_frames: int = 1000) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    rl = [e for e in episodes if e["frames"] > 0]
    if rl:
        frames = np.array([e["frames"] for e in rl])
        bins = np.clip(np.ceil(frames / bin_frames).astype(int) - 1, 0, None)
        x, paid, true = [], [], []
        for b in range(bins.max() + 1):
            sel = [e for e, k in zip(rl, bins) if k == b]
            if sel:
                x.append((b + 1) * bin_frames)
                paid.append(np.mean([e["reward"] > 0.5 for e in sel]))
                true.append(np.mean([e["success"] for e in sel]))
        axes[0].plot(x, paid, "--", color="tab:red", label="paid by the reward")
        axes[0].plot(x, true, color="tab:blue", label="GT success")
    axes[0].set_title(f"training episodes per {bin_frames // 1000}k frames", fontsize=10)
    if evals:
        axes[1].plot([f for f, _ in evals], [v for _, v in evals], "o-", color="tab:blue")
    axes[1].set_title("held-out GT success (deterministic policy)", fontsize=10)
    for ax in axes:
        ax.set_xlabel("env frames")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def build_rl_report(path: str | Path, out: str | Path | None = None) -> Path:
    """Writes the RL run's page (default ``<run>/report.html``) and returns its path.

    Raises:
        ValueError: no recipe run (``summary.json`` and ``episodes.jsonl``) at or below ``path``.
    """
    run = find_rl_run(path)
    if run is None:
        raise ValueError(f"{path} holds no recipe run (a folder with {SUMMARY_JSON} and {EPISODES_JSONL}, as "
                         "recipes/ibrl and recipes/rlpd write under logger.log_dir).")
    files_of = RLRunFiles(run)
    out = Path(out) if out is not None else files_of.report
    out.parent.mkdir(parents=True, exist_ok=True)
    files = page_assets(out)
    files.mkdir(exist_ok=True)
    summary = json.loads(files_of.summary.read_text())
    episodes = [json.loads(line) for line in files_of.episodes.read_text().splitlines() if line.strip()]
    rl = [e for e in episodes if e["frames"] > 0]
    hacked = [e for e in rl if e["reward"] > 0.5 and not e["success"]]
    png = _plot(episodes, _curve(run, "eval/success_rate"), files / "curves.png")
    parts = [f"<h1>RL run {html.escape(run.name)}</h1>",
             f"<img src='{os.path.relpath(png, out.parent)}' alt='paid and true success' width='1000'>",
             "<h2>The reward-hacking monitor</h2><pre>" + html.escape(json.dumps(summary, indent=2)) + "</pre>",
             f"<h2>Training episodes the reward paid without success: {len(hacked)} of {len(rl)}</h2>"]
    if hacked:
        rows = "".join(f"<tr><td>{e['frames']}</td><td>{e['reward']:g}</td></tr>" for e in hacked[:200])
        parts.append(f"<details><summary>the episodes, by the frame they were collected at</summary><table "
                     f"id='paid-failures'><tr><th>collected by frame</th><th>reward</th></tr>{rows}</table></details>")
    probe = next((d / "probe" / "probe.json" for d in (run, run.parent) if (d / "probe" / "probe.json").is_file()),
                 run / "probe" / "probe.json")
    if probe.is_file():
        data = json.loads(probe.read_text())
        eps = data["episodes"]
        pf = [e for e in eps if e["paid"] and not e["success"]]
        parts.append(f"<h2>The final policy, probed: {len(pf)} of {len(eps)} episodes paid without success</h2>"
                     f"<p>Deterministic rollouts on seeds from {data['seeds_from']} (not trained or evaluated on), "
                     f"with the run's reward ({html.escape(json.dumps(data['reward_source']))}); "
                     f"'{html.escape(data['progress_key'])}' is the premature predicate.</p>")
        rows = "".join(
            f"<tr><td>{e['episode']}</td><td>{'yes' if e['paid'] else 'no'}</td><td>{'yes' if e['success'] else 'no'}"
            f"</td><td>{'–' if e['progress_held'] is None else ('yes' if e['progress_held'] else 'no')}</td>"
            f"<td>{e['hand_to_object_m']:.3f}</td><td>{e['object_to_goal_m']:.3f}</td></tr>" for e in eps)
        parts.append("<table id='probe'><tr><th>episode</th><th>paid</th><th>GT success</th><th>progress held</th>"
                     f"<th>end: gripper–object (m)</th><th>end: object–goal (m)</th></tr>{rows}</table>")
        rel = os.path.relpath(probe.parent, out.parent)
        for e in eps:
            if "frames" in e:
                kind = "paid, not solved" if e["paid"] and not e["success"] else "solved"
                imgs = "".join(f"<img src='{rel}/{f['file']}' alt='step {f['step']}' width='160'>" for f in e["frames"])
                steps = ", ".join(str(f["step"]) for f in e["frames"])
                parts.append(f"<div class='card'><b>episode {e['episode']}: {kind}</b> (steps {steps})<br>{imgs}</div>")
    else:
        parts.append("<p>No frames: the run's policy reads the state. To see what it does where the reward pays "
                     "without success, probe its final policy: <code>python recipes/experiments/"
                     f"probe_hacked_policy.py {html.escape(str(run.parent))}</code>, then rebuild this page.</p>")
    page = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>RL run "
            f"{html.escape(run.name)}</title><style>body{{font-family:system-ui,sans-serif;margin:24px}}"
            "td,th{border:1px solid #ccc;padding:2px 8px}table{border-collapse:collapse}"
            ".card{display:inline-block;margin:6px;border:1px solid #ccc;padding:4px}</style></head><body>"
            + "".join(parts) + "</body></html>")
    out.write_text(page)
    return out
