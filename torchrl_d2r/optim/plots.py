"""PNG plots of an optimization run (the paper's Fig. 3 and Tables 1-2, for one task).

Every plot names what it shows — the split of D_sub, the demo, the decision threshold — so a PNG read on its
own (in a report, a chat) is not ambiguous.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from torchrl_d2r.optim.threshold import roc_auc, roc_curve
from torchrl_d2r.run_files import RunFiles, read_jsonl
from torchrl_d2r.vlm.base import decide_success

__all__ = ["plot_objective_curves", "plot_confusions", "plot_demo_decisions", "plot_clip_scores", "write_run_plots"]

SPLIT_NAMES = {"optimize": "optimization split", "test": "held-out test split"}

# Short runs (a smoke run, `scripts/main.sh`) get a linear step axis with integer ticks; a log axis over 1-4 steps
# shows a single "10^0" tick.
LOG_STEPS_FROM = 20


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: str | Path) -> Path:
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    _plt().close(fig)
    return Path(out)


def objective_figure(run_dir: str | Path, *, lam: float | None = None):
    """The figure of :func:`plot_objective_curves` (returned open, for tests and notebooks)."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    plt = _plt()
    run_dir = Path(run_dir)
    fig, ax = plt.subplots(figsize=(6, 4))
    best = (None, -np.inf, None)
    last_step = 0
    for name, log in RunFiles(run_dir).step_logs().items():
        steps = read_jsonl(log)  # a cut last line (a run in progress, or killed) is left out
        xs = [s["step"] for s in steps]
        ys, cur = [], -np.inf
        for s in steps:
            if s.get("accepted") and s.get("objective") is not None:
                cur = s["objective"]
            ys.append(cur)
        last_step = max([last_step, *xs])
        ax.step(xs, ys, where="post", label=name, alpha=0.8)
        if ys and ys[-1] > best[1]:
            best = (xs[int(np.argmax(ys))], ys[-1], name)
    if best[0] is not None:
        ax.scatter([best[0]], [best[1]], marker="*", s=150, color="k", zorder=5, label=f"best ({best[2]})")
    if last_step + 1 >= LOG_STEPS_FROM:  # the paper's Fig. 3b: most acceptances come early
        ax.set_xscale("symlog", linthresh=1)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.set_xlabel("step (log scale past 1)")
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("step")
    ax.set_xlim(left=0)
    lam_text = "λ" if lam is None else f"{lam:g}"
    ax.set_ylabel(f"objective TNR + {lam_text}·TPR (incumbent)")
    ax.set_title(f"incumbent's objective on the {SPLIT_NAMES['optimize']}, per run", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return fig


def plot_objective_curves(run_dir: str | Path, out: str | Path, *, lam: float | None = None) -> Path:
    """The incumbent's objective on the optimization split over steps for every run, best marked (like Fig. 3b).

    Steps are log-scaled past step 1 for runs of 20 steps or more, linear with integer ticks for shorter ones.

    Args:
        run_dir: the run directory (its runs' step logs, :class:`~torchrl_d2r.run_files.RunFiles`).
        out: the PNG to write.

    Keyword Args:
        lam: λ of the objective, printed in the axis label.
    """
    return _save(objective_figure(run_dir, lam=lam), out)


def confusion_figure(before: dict, after: dict, *, split: str = "optimize", threshold: float | None = None):
    """The figure of :func:`plot_confusions`."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(7, 3.4))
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
    n = sum(int(before[k]) for k in ("TP", "FP", "TN", "FN"))
    rule = "" if threshold is None else f', decision P("1") > {threshold:g}'
    fig.suptitle(f"{SPLIT_NAMES.get(split, split)}: {n} clips{rule}", fontsize=10)
    return fig


def plot_confusions(before: dict, after: dict, out: str | Path, *, split: str = "optimize",
                    threshold: float | None = None) -> Path:
    """Confusion matrices (rates, with counts) before and after optimization, like Tables 1-2.

    Args:
        before: the initial instruction's confusion (``Confusion.as_dict()``).
        after: the optimized instruction's.
        out: the PNG to write.

    Keyword Args:
        split: which split of D_sub the matrices are on (``"optimize"`` or ``"test"``), in the title.
        threshold: the critic's decision threshold, in the title.
    """
    return _save(confusion_figure(before, after, split=split, threshold=threshold), out)


def demo_decisions_figure(labels, p_before, p_after, threshold: float = 0.5, *, demo: int | None = None,
                          split: str = "optimize"):
    """The figure of :func:`plot_demo_decisions`."""
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    t = np.arange(len(labels))
    fig, axes = plt.subplots(3, 1, figsize=(7, 4.4), sharex=True)
    axes[0].step(t, np.asarray(labels, float), where="post", color="tab:blue")
    axes[0].set_ylabel("label")
    axes[0].set_yticks([0, 1])
    for ax, p, name in [(axes[1], p_before, "before"), (axes[2], p_after, "after")]:
        ax.plot(t, p, color="tab:gray", lw=1, label='P("1")')
        ax.axhline(threshold, color="tab:gray", lw=0.8, ls="--", label=f"threshold {threshold:g}")
        ax.step(t, decide_success(np.asarray(p, float), threshold).astype(float), where="post", color="tab:red",
                label="decision")
        ax.set_ylabel(name)
        ax.set_ylim(-0.05, 1.05)
    axes[1].legend(fontsize=7, loc="upper left", ncol=3)
    axes[2].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[2].set_xlabel("frame t of the demo (the clip ending at t)")
    which = "a demo" if demo is None else f"demo episode {demo}"
    fig.suptitle(f'{which} ({SPLIT_NAMES.get(split, split)}): critic P("1") and decision (> {threshold:g}) '
                 "before and after", fontsize=9)
    return fig


def plot_demo_decisions(labels, p_before, p_after, out: str | Path, threshold: float = 0.5, *,
                        demo: int | None = None, split: str = "optimize") -> Path:
    """The critic's P("1") and decision along one demo before and after, vs the labels (like Fig. 3a).

    Args:
        labels: the demo's clip labels, one per frame.
        p_before: P("1") of the initial instruction per clip.
        p_after: P("1") of the optimized instruction per clip.
        out: the PNG to write.
        threshold: the decision threshold (drawn, and in the title).

    Keyword Args:
        demo: the demo's episode index, in the title.
        split: the split the demo belongs to, in the title.
    """
    return _save(demo_decisions_figure(labels, p_before, p_after, threshold, demo=demo, split=split), out)


def clip_scores_figure(splits: dict[str, dict[str, list[dict]]], *, threshold: float = 0.5):
    """The figure of :func:`plot_clip_scores`."""
    plt = _plt()
    rows = [s for s in splits if any(splits[s].values())]
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 3.6 * len(rows)), squeeze=False)
    rng = np.random.default_rng(0)  # the strip plot's jitter only
    for (roc, strip), split in zip(axes, rows):
        names = [w for w in ("initial", "best") if splits[split].get(w)]
        for k, which in enumerate(names):
            recs = splits[split][which]
            p = np.array([np.nan if r["p1"] is None else r["p1"] for r in recs], float)
            y = np.array([r["label"] for r in recs], bool)
            color = ("tab:gray", "tab:green")[k]
            if y.any() and not y.all():
                fpr, tpr = roc_curve(p, y)
                auc = roc_auc(np.nan_to_num(p, nan=-1.0), y)
                roc.plot(fpr, tpr, color=color, lw=1.6, label=f"{which} (AUC {auc:.3f})")
                decided = p > threshold  # unscored (nan) clips are "no success"
                roc.plot(decided[~y].mean(), decided[y].mean(), "o", color=color, ms=6)
            for label in (False, True):
                sel = y == label
                x = 2 * k + int(label) + rng.uniform(-0.18, 0.18, sel.sum())
                strip.plot(x, np.nan_to_num(p[sel], nan=-0.05), ".", color=("tab:blue", "tab:red")[label],
                           alpha=0.6, ms=4)
        roc.plot([0, 1], [0, 1], color="tab:gray", lw=0.6, ls=":")
        roc.set_xlabel("FPR")
        roc.set_ylabel("TPR")
        roc.set_title(f"{SPLIT_NAMES.get(split, split)}: ROC of P(\"1\"), ● at the threshold {threshold:g}",
                      fontsize=9)
        roc.legend(fontsize=8, loc="lower right")
        strip.axhline(threshold, color="tab:gray", lw=0.8, ls="--")
        strip.set_xticks(range(2 * len(names)),
                         [f"{w}\n{lab}" for w in names for lab in ("not yet", "success")], fontsize=8)
        strip.set_ylim(-0.1, 1.05)
        strip.set_ylabel('P("1") per clip')
        strip.set_title(f"{SPLIT_NAMES.get(split, split)}: P(\"1\") by label (- - threshold; unscored at -0.05)",
                        fontsize=9)
    return fig


def plot_clip_scores(splits: dict[str, dict[str, list[dict]]], out: str | Path, *, threshold: float = 0.5) -> Path:
    """The ROC curve of P("1") and every clip's P("1") against its label, per split, for the initial and the best
    instruction (a run's ``clip_scores.json`` ``splits``).

    Args:
        splits: ``{split: {"initial" | "best": [clip record with "p1" and "label"]}}``.
        out: the PNG to write.

    Keyword Args:
        threshold: the decision threshold (its point on each curve, its line on the strips).
    """
    return _save(clip_scores_figure(splits, threshold=threshold), out)


def write_run_plots(optimizer, result) -> list[Path]:
    """The plots of a finished run into ``run_dir/plots/``: ``objective.png``, ``confusion.png``
    (optimization split), ``confusion_test.png`` (when there is a held-out split) and ``demo_decisions.png``."""
    plots = RunFiles(optimizer.run_dir).plots
    plots.mkdir(exist_ok=True)
    threshold = optimizer.critic.threshold
    out = [plot_objective_curves(optimizer.run_dir, plots / "objective.png", lam=optimizer.settings.lam),
           plot_confusions(result.initial["confusion"], result.confusion, plots / "confusion.png",
                           split="optimize", threshold=threshold)]
    if result.test_confusion is not None and result.initial.get("test_confusion") is not None:
        out.append(plot_confusions(result.initial["test_confusion"], result.test_confusion,
                                   plots / "confusion_test.png", split="test", threshold=threshold))
    before = optimizer.evaluate(result.initial["instruction"])
    after = optimizer.evaluate(result.instruction)
    demo = before.clips[0].demo
    rows = [i for i, c in enumerate(before.clips) if c.demo == demo]
    labels = [before.clips[i].label for i in rows]
    out.append(plot_demo_decisions(labels, before.p_success[rows], after.p_success[rows], plots / "demo_decisions.png",
                                   threshold, demo=before.clips[0].episode_index, split="optimize"))
    return out
