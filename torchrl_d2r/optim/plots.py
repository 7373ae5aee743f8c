"""PNG plots of an optimization run (the paper's Fig. 3 and Tables 1-2, for one task)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["plot_objective_curves", "plot_confusions", "plot_demo_decisions", "write_run_plots"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_objective_curves(run_dir: str | Path, out: str | Path) -> Path:
    """The incumbent's objective over steps for every run, steps log-scaled (like Fig. 3b), best marked."""
    plt = _plt()
    run_dir = Path(run_dir)
    fig, ax = plt.subplots(figsize=(6, 4))
    best = (None, -np.inf, None)
    for log in sorted((run_dir / "runs").glob("*/steps.jsonl")):
        steps = [json.loads(x) for x in log.read_text().splitlines()]
        xs = [s["step"] + 1 for s in steps]
        ys, cur = [], -np.inf
        for s in steps:
            if s.get("accepted") and s.get("objective") is not None:
                cur = s["objective"]
            ys.append(cur)
        ax.step(xs, ys, where="post", label=log.parent.name, alpha=0.8)
        if ys and ys[-1] > best[1]:
            best = (xs[int(np.argmax(ys))], ys[-1], log.parent.name)
    if best[0] is not None:
        ax.scatter([best[0]], [best[1]], marker="*", s=150, color="k", zorder=5, label=f"best ({best[2]})")
    ax.set_xscale("log")
    ax.set_xlabel("step + 1 (log scale)")
    ax.set_ylabel("objective TNR + λ·TPR (incumbent)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def plot_confusions(before: dict, after: dict, out: str | Path) -> Path:
    """Confusion matrices (rates, with counts) before and after optimization, like Tables 1-2."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(7, 3.2))
    for ax, (title, c) in zip(axes, [("before (initial instruction)", before), ("after (optimized)", after)]):
        m = np.array([[c["TPR"], c["FNR"]], [c["FPR"], c["TNR"]]])
        counts = np.array([[c["TP"], c["FN"]], [c["FP"], c["TN"]]])
        ax.imshow(m, vmin=0, vmax=1, cmap="Blues")
        for i in range(2):
            for j in range(2):
                ax.text(j, i, f"{100 * m[i, j]:.1f}%\n({counts[i, j]})", ha="center", va="center",
                        color="white" if m[i, j] > 0.5 else "black")
        ax.set_xticks([0, 1], ["critic 1", "critic 0"])
        ax.set_yticks([0, 1], ["label 1", "label 0"])
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def plot_demo_decisions(labels, p_before, p_after, out: str | Path, threshold: float = 0.5) -> Path:
    """The critic's P("1") and decision along one demo before and after, vs the ground truth (like Fig. 3a)."""
    plt = _plt()
    t = np.arange(len(labels))
    fig, axes = plt.subplots(3, 1, figsize=(7, 4), sharex=True)
    axes[0].step(t, np.asarray(labels, float), where="post", color="tab:blue")
    axes[0].set_ylabel("GT")
    for ax, p, name in [(axes[1], p_before, "before"), (axes[2], p_after, "after")]:
        ax.plot(t, p, color="tab:gray", lw=1, label='P("1")')
        ax.step(t, (np.asarray(p) > threshold).astype(float), where="post", color="tab:red", label="decision")
        ax.set_ylabel(name)
        ax.set_ylim(-0.05, 1.05)
    axes[1].legend(fontsize=7, loc="upper left")
    axes[2].set_xlabel("frame t of the demo")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def write_run_plots(optimizer, result) -> list[Path]:
    """All three plots of a finished run into ``run_dir/plots/``."""
    plots = optimizer.run_dir / "plots"
    plots.mkdir(exist_ok=True)
    out = [plot_objective_curves(optimizer.run_dir, plots / "objective.png"),
           plot_confusions(result.initial["confusion"], result.confusion, plots / "confusion.png")]
    before = optimizer.evaluate(result.initial["instruction"])
    after = optimizer.evaluate(result.instruction)
    demo = before.clips[0].demo
    rows = [i for i, c in enumerate(before.clips) if c.demo == demo]
    labels = [before.clips[i].label for i in rows]
    out.append(plot_demo_decisions(labels, before.p_success[rows], after.p_success[rows], plots / "demo_decisions.png",
                                   optimizer.critic.threshold))
    return out
