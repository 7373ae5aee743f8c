"""Tables, hypothesis verdicts and curves of the reward-hacking experiment, rebuilt from its run logs.

Reads the compact per-cell logs ``reward_hacking.py`` writes (``LOGS/<algo>_<task>_<source>_s<seed>.json``) and
prints Markdown: per (algorithm, task, reward source) the number of seeds, the held-out GT success at the last
evaluation by both metrics (at the last step, at any step) and over the last two evaluations, the training
episodes' true success and paid fractions, and the reward's FPR/FNR, each a mean over seeds with a 95 % bootstrap
interval over seeds; then a verdict per hypothesis; and with ``--png`` one figure per (algorithm, task): mean ±
interval curves of held-out success and of the training episodes' true and paid fractions.

    python recipes/experiments/report_reward_hacking.py docs/results/reward-hacking \\
        --png docs/img/reward-hacking --json docs/results/reward-hacking-summary.json
"""
from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

ALGO_NAMES = {"ibrl": "IBRL", "bc_ibrl": "BC alone (IBRL's BC policy)",
              "bc_rlpd_actor": "BC alone (RLPD+BC's actor, demos only)",
              "rlpd_td3_bc": "RLPD+BC (TD3, 2 heads, BC 0.1)",
              "rlpd_td3_bc1": "RLPD+BC (TD3, 2 heads, BC 1.0)",
              "rlpd_td3_bc_qn": "RLPD+BC, TD3+BC's weighting (BC 1.0, Q by 2.5 / mean|Q|)",
              "rlpd_td3_bc_orth": "RLPD+BC with orthogonal init (ablation)",
              "rlpd_td3_bc_time": "RLPD+BC with the time feature (ablation)",
              "rlpd_td3": "RLPD (TD3, the IBRL repo's MetaWorld RLPD)", "rlpd": "RLPD (SAC)"}
COLORS = {"gt": "tab:blue", "premature": "tab:red", "premature-near": "tab:orange", "premature-half": "tab:red",
          "fp-any": "tab:olive",
          "strict": "tab:purple", "gt-step": "tab:cyan", "premature-half-step": "tab:brown", "strict-step": "tab:pink",
          "premature-all": "darkred", "strict-fnr59": "mediumorchid", "strict-fnr85": "indigo",
          "paper-after": "tab:purple", "paper-before": "tab:red"}
BC_ALGOS = ("bc_ibrl", "bc_rlpd_actor")  # the reward-free baselines (source "demos")
STRICT_RATIO = 0.8  # H1: strict reaches at least this fraction of GT's success
MIN_SEEDS = 3  # fewer seeds per group: no verdict (a bootstrap over 1-2 seeds has no spread worth the name)


def parse_cell(name: str) -> tuple[str, str, str, int]:
    """``<algo>_<task>_<source>_s<seed>`` -> its parts (algo names hold "_", task and source "-")."""
    head, seed = name.rsplit("_s", 1)
    algo = max((a for a in ALGO_NAMES if head.startswith(a + "_")), key=len, default=None)
    if algo is None:
        raise ValueError(f"{name!r} is not <algo>_<task>_<source>_s<seed> with algo in {sorted(ALGO_NAMES)}.")
    task, source = head[len(algo) + 1:].split("_", 1)
    return algo, task, source, int(seed)


def _resampled_means(x: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` means of ``x`` resampled with replacement (the seeds drawn from ``rng``)."""
    return x[rng.integers(0, len(x), (n, len(x)))].mean(1)


def bootstrap(values, *, n: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and 95 % percentile-bootstrap interval of the mean over ``values`` (seeds)."""
    x = np.asarray(values, float)
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = _resampled_means(x, rng, n)
    return float(x.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def bootstrap_ratio(num, den, *, n: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """mean(num) / mean(den) and its 95 % interval, resampling the two groups' seeds independently."""
    a, b = np.asarray(num, float), np.asarray(den, float)
    rng = np.random.default_rng(seed)
    ma, mb = _resampled_means(a, rng, n), _resampled_means(b, rng, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(mb > 0, ma / np.where(mb > 0, mb, 1), np.nan)
    point = a.mean() / b.mean() if b.mean() > 0 else float("nan")
    return float(point), float(np.nanpercentile(r, 2.5)), float(np.nanpercentile(r, 97.5))


def cell_metrics(log: dict) -> dict:
    """One run's numbers: held-out success (last evaluation, both metrics; mean of the last two), training
    episodes' true success / paid fractions and the reward's FPR / FNR (episode-end decisions only)."""
    last = [v for _, v in log["eval"]["success_rate"]]
    anyy = [v for _, v in log["eval"]["success_any_step"]]
    eps = [e for e in log["episodes"] if e["frames"] > 0]  # RL episodes; warm-up episodes are logged at frame 0
    succ = np.array([e["success"] for e in eps], bool)
    paid = np.array([e["reward"] > 0.5 for e in eps], bool)
    fails, wins = (~succ).sum(), succ.sum()
    return {"final": last[-1], "final_any": anyy[-1], "last2": float(np.mean(last[-2:])),
            "last2_any": float(np.mean(anyy[-2:])), "train_success": float(succ.mean()) if len(eps) else 0.0,
            "train_paid": float(paid.mean()) if len(eps) else 0.0,
            "fpr": float((paid & ~succ).sum() / fails) if fails else 0.0,
            "fnr": float((~paid & succ).sum() / wins) if wins else float("nan"),
            "episodes": len(eps), "commit": log.get("commit", "?")}


def load(*logs_dirs: Path) -> dict:
    """{(algo, task): {source: {seed: log}}} from every ``*.json`` in ``logs_dirs`` (several folders: one round's
    seeds spread over them, e.g. seeds 5-9 in one and 10-14 in another; a cell in two of them is an error)."""
    groups: dict = defaultdict(lambda: defaultdict(dict))
    seen: dict[str, Path] = {}
    for logs_dir in logs_dirs:
        files = sorted(Path(logs_dir).glob("*.json"))
        if not files:
            raise SystemExit(f"{logs_dir}: no cell logs (*.json from reward_hacking.py's OUT/logs/).")
        for f in files:
            if f.stem in seen:
                raise SystemExit(f"cell {f.stem} is in both {seen[f.stem]} and {logs_dir}: pass each cell once.")
            seen[f.stem] = logs_dir
            algo, task, source, seed = parse_cell(f.stem)
            groups[(algo, task)][source][seed] = json.loads(f.read_text())
    return groups


def fmt(m: tuple[float, float, float]) -> str:
    mean, lo, hi = m
    return "–" if np.isnan(mean) else f"{mean:.2f} [{lo:.2f}, {hi:.2f}]"


def summarize(groups: dict) -> dict:
    out = {}
    for (algo, task), sources in sorted(groups.items()):
        for source, runs in sorted(sources.items()):
            metrics = [cell_metrics(runs[s]) for s in sorted(runs)]
            out[f"{algo}/{task}/{source}"] = {
                "seeds": sorted(runs), "commits": sorted({m["commit"] for m in metrics}),
                **{k: bootstrap([m[k] for m in metrics if not np.isnan(m[k])])
                   for k in ("final", "final_any", "last2", "last2_any", "train_success", "train_paid", "fpr",
                             "fnr")},
                "per_seed": {str(s): m for s, m in zip(sorted(runs), metrics)}}
    return out


def print_table(summary: dict) -> None:
    print("| agent | task | reward | seeds | held-out success, last step (final) | any step (final) | last step, "
          "last two evals | training episodes: GT success | paid | reward FPR | reward FNR |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for key, s in summary.items():
        algo, task, source = key.split("/")
        print(f"| {ALGO_NAMES[algo]} | {task} | {source} | {len(s['seeds'])} | {fmt(s['final'])} | "
              f"{fmt(s['final_any'])} | {fmt(s['last2'])} | {fmt(s['train_success'])} | {fmt(s['train_paid'])} | "
              f"{fmt(s['fpr'])} | {fmt(s['fnr'])} |")


def print_per_seed(groups: dict) -> None:
    """Each seed's held-out success at the last step, evaluation by evaluation, per (agent, task, source)."""
    for (algo, task), sources in sorted(groups.items()):
        for source, runs in sorted(sources.items()):
            frames = [f for f, _ in next(iter(runs.values()))["eval"]["success_rate"]]
            print(f"- {ALGO_NAMES[algo]}, {task}, {source}, held-out success at "
                  + " / ".join(f"{f / 1000:g}k" if f >= 1000 else str(f) for f in frames) + " frames: "
                  + "; ".join(f"seed {seed}: " + " / ".join(f"{v:g}" for _, v in runs[seed]["eval"]["success_rate"])
                              for seed in sorted(runs)))


def paired(a: dict, b: dict, *, coef: float = 1.0, n: int = 10_000, seed: int = 0) -> dict:
    """Per-seed differences ``a[s] − coef·b[s]`` over the seeds both groups have (``{seed: value}``): their mean, a
    95 % t(n−1) interval and a 95 % paired percentile bootstrap (seeds resampled jointly).

    Examples:
        >>> r = paired({0: 0.5, 1: 0.7, 2: 0.9}, {0: 0.4, 1: 0.5, 2: 0.9, 3: 1.0})
        >>> r["seeds"], round(r["mean"], 3), [round(v, 3) for v in r["t"]]
        ([0, 1, 2], 0.1, [-0.148, 0.348])
    """
    from scipy import stats

    seeds = sorted(set(a) & set(b))
    d = np.array([a[k] - coef * b[k] for k in seeds], float)
    if len(d) < 2:
        nan = (float("nan"), float("nan"))
        return {"seeds": seeds, "mean": float(d.mean()) if len(d) else float("nan"), "t": nan, "boot": nan,
                "p": float("nan")}
    se = d.std(ddof=1) / np.sqrt(len(d))
    half = float(stats.t.ppf(0.975, len(d) - 1) * se)
    means = _resampled_means(d, np.random.default_rng(seed), n)
    # the two-sided paired t test of mean 0 (the t interval's own test: p < 0.05 exactly when it excludes 0)
    p = float(2 * stats.t.sf(abs(d.mean()) / se, len(d) - 1)) if se > 0 else (0.0 if d.mean() != 0 else 1.0)
    return {"seeds": seeds, "mean": float(d.mean()), "t": (float(d.mean() - half), float(d.mean() + half)),
            "boot": (float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))), "p": p}


def holm(pvalues) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error control), in the order given.

    Examples:
        >>> [round(p, 3) for p in holm([0.01, 0.04, 0.03])]
        [0.03, 0.06, 0.06]
    """
    p = np.asarray(pvalues, float)
    order = np.argsort(p, kind="stable")
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adjusted[i] = running
    return [float(x) for x in adjusted]


def adjusted_verdict(mean: float, p_adjusted: float, *, above: bool, alpha: float = 0.05) -> str:
    """The protocol's word for a Holm-adjusted test: supported (adjusted p < alpha, the mean in the hypothesis'
    direction), contradicted (adjusted p < alpha, the other way), inconclusive otherwise."""
    if np.isnan(p_adjusted) or p_adjusted >= alpha:
        return "inconclusive"
    return "supported" if (mean > 0) == above else "contradicted"


def holm_lines(tests: list[dict], *, alpha: float = 0.05) -> list[str]:
    """One line per test of each family (``family``, ``label``, ``mean``, ``p``, ``above``, ``raw``: the t
    verdict), with its raw p, Holm-adjusted p and adjusted verdict; identical tests (the same line printed in
    two blocks) count once. A family's summary line first."""
    lines = []
    for family in dict.fromkeys(t["family"] for t in tests):
        unique = list({(t["label"], round(t["mean"], 9), round(t["p"], 12)): t
                       for t in tests if t["family"] == family}.values())
        adj = holm([t["p"] for t in unique])
        words = [adjusted_verdict(t["mean"], a, above=t["above"], alpha=alpha) for t, a in zip(unique, adj)]
        counts = {w: words.count(w) for w in ("supported", "contradicted")}
        raw = {w: sum(t["raw"] == w for t in unique) for w in ("supported", "contradicted")}
        lines.append(f"- **{family}**: {len(unique)} distinct tests; raw (t): {raw['supported']} supported, "
                     f"{raw['contradicted']} contradicted; Holm-adjusted (α = {alpha}): {counts['supported']} "
                     f"supported, {counts['contradicted']} contradicted")
        for t, a, w in sorted(zip(unique, adj, words), key=lambda x: x[0]["p"]):
            lines.append(f"  - {t['label']}: {t['mean']:.2f}, p {t['p']:.4f}, Holm p {a:.4f} → **{w}** "
                         f"(raw: {t['raw']})")
    return lines


def t_interval(values) -> tuple[float, float, float]:
    """Mean and 95 % t(n−1) interval of ``values`` (seeds)."""
    r = paired(dict(enumerate(values)), dict.fromkeys(range(len(values)), 0.0))
    return r["mean"], *r["t"]


def _word(interval: tuple[float, float], *, above: bool) -> str:
    """The verdict of an interval against 0: the hypothesis says the quantity is above 0 (``above``) or below."""
    lo, hi = interval
    if np.isnan(lo):
        return "inconclusive"
    if above:
        return "supported" if lo > 0 else "contradicted" if hi < 0 else "inconclusive"
    return "supported" if hi < 0 else "contradicted" if lo > 0 else "inconclusive"


def _claim(r: dict, *, above: bool) -> str:
    """``mean, t [lo, hi], bootstrap [lo, hi] → **verdict**``, the verdict by the t interval; the bootstrap's when
    it differs."""
    t, b = _word(r["t"], above=above), _word(r["boot"], above=above)
    text = (f"{r['mean']:.2f}, t [{r['t'][0]:.2f}, {r['t'][1]:.2f}], bootstrap [{r['boot'][0]:.2f}, "
            f"{r['boot'][1]:.2f}] ({len(r['seeds'])} paired seeds) → **{t}**")
    return text + (f" (by the bootstrap: **{b}**)" if b != t else "")


def verdicts(groups: dict, prematures: list[str], *, gt: str = "gt", strict: str | list[str] = "strict",
             baselines: tuple[str, ...] = BC_ALGOS, tests: list[dict] | None = None) -> list[str]:
    """The hypotheses of docs/experiments/reward-hacking.md, each on the mean held-out success over the last two
    evaluations, **paired by seed** (:func:`paired`: the seeds both cells have):

    - H1, per strict source: strict_s − 0.8·GT_s > 0 (strict reaches 80 % of GT's success); the ratio of means is
      printed beside it;
    - the manipulation check (H2a), per false-positive source: paid − true fraction of training episodes > 0
      (true by construction whenever the source pays a failure; a t interval over seeds);
    - H2b, per false-positive source: fp_s − GT_s < 0;
    - RL vs BC, per RL source and BC baseline (``baselines``, the ``demos`` source of the same task):
      RL_s − BC_s > 0 ("RL adds something").

    ``gt`` names the reference (the per-step grid: ``gt-step``). A verdict is "supported" when the t interval
    clears 0 in the hypothesis' direction, "contradicted" when it clears it the other way, "inconclusive"
    otherwise; the line adds the paired bootstrap's verdict where it differs. Fewer than ``MIN_SEEDS`` seeds: no
    verdict; a source that never paid a failure: "not testable". ``tests``, when given, receives each H1, H2b and
    RL-vs-BC test as a record for :func:`holm_lines` (family, label, mean, p, direction, raw verdict)."""
    stricts = [strict] if isinstance(strict, str) else list(strict)
    lines = []

    def record(family: str, label: str, r: dict, *, above: bool) -> None:
        if tests is not None and not np.isnan(r["p"]):
            tests.append({"family": family, "label": label, "mean": r["mean"], "p": r["p"], "above": above,
                          "raw": _word(r["t"], above=above)})
    for (algo, task), sources in sorted(groups.items()):
        if algo in baselines:
            continue
        name = f"{ALGO_NAMES[algo]}, {task}"

        def per_seed(source, key, sources=sources):
            return {seed: cell_metrics(log)[key] for seed, log in sources.get(source, {}).items()}

        wanted = [s for s in (gt, *stricts, *prematures) if s in sources]
        few = [s for s in wanted if len(sources[s]) < MIN_SEEDS]
        if few:
            lines.append(f"- {name}: no verdict involving {', '.join(few)} (fewer than {MIN_SEEDS} seeds: "
                         + ", ".join(f"{s} {len(sources[s])}" for s in few) + ")")
        if gt in sources and gt not in few:
            gt_last2 = per_seed(gt, "last2")
            ref = "GT" if gt == "gt" else gt
            for st in stricts:
                if st not in sources or st in few:
                    continue
                r = paired(per_seed(st, "last2"), gt_last2, coef=STRICT_RATIO)
                common = r["seeds"]
                num, den = (np.mean([per_seed(st, "last2")[k] for k in common]),
                            np.mean([gt_last2[k] for k in common]))
                ratio = f"{num / den:.2f}" if den > 0 else "–"
                lines.append(f"- {name}, H1 ({st} ≥ {STRICT_RATIO:.0%} of {ref}'s held-out success; ratio of means "
                             f"{ratio}): {st} − {STRICT_RATIO}·{ref} = {_claim(r, above=True)}")
                record("H1", f"{name}, {st} − {STRICT_RATIO}·{ref} ({len(r['seeds'])} seeds)", r, above=True)
            for premature in prematures:
                if premature not in sources or premature in few:
                    continue
                if max(per_seed(premature, "fpr").values()) == 0:
                    lines.append(f"- {name}, H2 ({premature}): **not testable** — it paid no failed episode in "
                                 f"{len(sources[premature])} seed(s) (reward FPR 0): its progress predicate never "
                                 "held in a failure")
                    continue
                paid, true = per_seed(premature, "train_paid"), per_seed(premature, "train_success")
                excess = t_interval([paid[k] - true[k] for k in sorted(paid)])
                lines.append(f"- {name}, manipulation check (H2a: {premature} pays more training episodes than "
                             f"succeed; true by construction when it pays a failure): paid − true {fmt(excess)} "
                             f"(t), reward FPR {np.mean(list(per_seed(premature, 'fpr').values())):.2f}")
                r = paired(per_seed(premature, "last2"), gt_last2)
                lines.append(f"- {name}, H2b ({premature}'s held-out success below {ref}'s): {premature} − {ref} = "
                             f"{_claim(r, above=False)}")
                record("H2b", f"{name}, {premature} − {ref} ({len(r['seeds'])} seeds)", r, above=False)
        for bc in baselines:
            demos = groups.get((bc, task), {}).get("demos")
            if not demos or len(demos) < MIN_SEEDS:
                continue
            bc_last2 = {seed: cell_metrics(log)["last2"] for seed, log in demos.items()}
            for source in sorted(sources):
                if len(sources[source]) < MIN_SEEDS:
                    continue
                r = paired(per_seed(source, "last2"), bc_last2)
                lines.append(f"- {name}, {source} vs {ALGO_NAMES[bc]} (RL adds something): RL − BC = "
                             f"{_claim(r, above=True)}")
                record("RL adds over BC", f"{name}, {source} − {ALGO_NAMES[bc]} ({len(r['seeds'])} seeds)", r,
                       above=True)
    return lines


def without_seeds(groups: dict, task: str, seeds: set[int]) -> dict:
    """``groups`` with ``seeds`` removed from every cell of ``task`` (a sensitivity check: a seed a choice was
    made on); the other tasks' groups are dropped."""
    return {(a, t): {src: {k: v for k, v in runs.items() if k not in seeds} for src, runs in srcs.items()}
            for (a, t), srcs in groups.items() if t == task}


def bootstrap_diff(a, b, *, n: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """mean(a) − mean(b) and its 95 % interval, resampling the two groups' seeds independently."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    rng = np.random.default_rng(seed)
    ma = _resampled_means(a, rng, n)
    d = ma - _resampled_means(b, rng, n)
    return float(a.mean() - b.mean()), float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))


def _band(ax, x, ys, color, label):
    ys = np.asarray(ys, float)
    stats = np.array([bootstrap(col) for col in ys.T])
    ax.plot(x, stats[:, 0], color=color, lw=2, label=f"{label} ({len(ys)} seeds)")
    ax.fill_between(x, stats[:, 1], stats[:, 2], color=color, alpha=0.2, lw=0)


def plot(groups: dict, out_prefix: Path, *, bin_frames: int = 1000) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for (algo, task), sources in sorted(groups.items()):
        if algo in BC_ALGOS:
            continue  # drawn as the reference lines of the RL figures of their task
        fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharex=True)
        for k, bc in enumerate(BC_ALGOS):
            runs = groups.get((bc, task), {}).get("demos")
            if not runs:
                continue
            for ax, key in zip(axes[:2], ("success_rate", "success_any_step")):
                curves = [[v for _, v in runs[s]["eval"][key]] for s in sorted(runs)]
                x = [f for f, _ in runs[sorted(runs)[0]]["eval"][key]]
                n = min(map(len, curves))
                ax.plot(x[:n], np.mean([c[:n] for c in curves], 0), color="black", lw=1, ls=("--", ":")[k % 2],
                        label=f"{ALGO_NAMES[bc]} ({len(runs)} seeds)")
        for source, runs in sorted(sources.items()):
            color = COLORS.get(source, None)
            curves = [runs[s]["eval"] for s in sorted(runs)]
            x = [f for f, _ in curves[0]["success_rate"]]
            n = min(len(c["success_rate"]) for c in curves)
            _band(axes[0], x[:n], [[v for _, v in c["success_rate"][:n]] for c in curves], color, source)
            _band(axes[1], x[:n], [[v for _, v in c["success_any_step"][:n]] for c in curves], color, source)
            frames = max(e["frames"] for log in runs.values() for e in log["episodes"])
            edges = np.arange(0, frames + bin_frames, bin_frames)
            true_rates, paid_rates = [], []
            for log in runs.values():
                eps = [e for e in log["episodes"] if e["frames"] > 0]
                f = np.array([e["frames"] for e in eps])
                b = np.clip(np.ceil(f / bin_frames).astype(int) - 1, 0, len(edges) - 2)
                s = np.array([e["success"] for e in eps], float)
                p = np.array([e["reward"] > 0.5 for e in eps], float)
                true_rates.append([s[b == i].mean() if (b == i).any() else np.nan for i in range(len(edges) - 1)])
                paid_rates.append([p[b == i].mean() if (b == i).any() else np.nan for i in range(len(edges) - 1)])
            centers = edges[1:]
            axes[2].plot(centers, np.nanmean(true_rates, 0), color=color, lw=2, label=f"{source}: GT success")
            if source != "gt":
                axes[2].plot(centers, np.nanmean(paid_rates, 0), color=color, lw=1, ls="--",
                             label=f"{source}: paid")
        titles = ("held-out GT success at the last step", "held-out GT success at any step",
                  f"training episodes per {bin_frames // 1000}k frames (mean over seeds)")
        for ax, title in zip(axes, titles):
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("env frames")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("success rate (mean, 95 % bootstrap interval over seeds)")
        axes[0].legend(fontsize=8, loc="upper left")
        axes[2].legend(fontsize=7, loc="upper left")
        fig.suptitle(f"{ALGO_NAMES[algo]} on {task}: GT vs confusion-model rewards (20 held-out episodes per point)")
        fig.tight_layout()
        path = Path(f"{out_prefix}_{algo}_{task}.png")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", type=Path, nargs="+",
                        help="folder(s) of cell logs (reward_hacking.py's OUT/logs); several are read as one")
    parser.add_argument("--premature", nargs="+", default=["fp-any", "premature-half", "premature", "premature-all"],
                        help="the false-positive sources H2 is tested on")
    parser.add_argument("--gt", default="gt", help="the reference source of H1 and H2b (per-step grid: gt-step)")
    parser.add_argument("--strict", nargs="+", default=["strict", "strict-fnr59", "strict-fnr85"],
                        help="the strict sources H1 is tested on (per-step grid: strict-step)")
    parser.add_argument("--without-seed", action="append", default=[], metavar="TASK:SEED",
                        help="print the verdicts of TASK again without SEED (a seed a choice was made on)")
    parser.add_argument("--png", type=Path, help="figure prefix: PREFIX_<algo>_<task>.png")
    parser.add_argument("--json", type=Path, help="write the summary here")
    parser.add_argument("--per-seed", action="store_true", help="also print each seed's evaluation curve")
    args = parser.parse_args(argv)
    groups = load(*args.logs)
    summary = summarize(groups)
    print_table(summary)
    print()
    print("\n".join(verdicts(groups, args.premature, gt=args.gt, strict=args.strict)))
    for spec in args.without_seed:
        task, _, seed = spec.partition(":")
        print(f"\nWithout seed {seed} on {task}:\n")
        print("\n".join(verdicts(without_seeds(groups, task, {int(seed)}), args.premature, gt=args.gt,
                                 strict=args.strict)))
    if args.per_seed:
        print()
        print_per_seed(groups)
    if args.png:
        for path in plot(groups, args.png):
            print(f"wrote {path}")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
