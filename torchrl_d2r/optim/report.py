"""``d2r report RUN``: one static HTML page per optimization run, to see what the critic gets wrong.

A finished ``d2r optimize`` run (and ``d2r evaluate --run RUN``) writes ``clip_scores.json`` — every clip's P("1"),
answer, decision and label under the initial and the best instruction, on both splits — and the frames the critic saw
of the clips the page shows (misjudged ones, and a seeded sample of right ones) as JPEGs in ``frames/``
(:class:`~torchrl_d2r.run_files.RunFiles` names the files). :func:`build_report` turns the run directory into
``report.html`` beside them: no server, no network, every image a relative file. It shows the objective, TPR and TNR
per step with every proposal accepted or rejected, each accepted instruction with a word-level diff to the one before,
the confusion matrices before and after on both splits, the galleries, and the run's settings and warnings. A run
still in progress (no ``best.json`` yet) gets a page that says so, with the steps logged so far.
"""
from __future__ import annotations

import difflib
import html
import json
import os
from pathlib import Path

import numpy as np

from torchrl_d2r.critics.best_json import read_best
from torchrl_d2r.optim.plots import plot_clip_scores
from torchrl_d2r.optim.run_data import RunData
from torchrl_d2r.optim.run_lock import RunDirectoryLock
from torchrl_d2r.run_files import CLIP_SCORES, SETTINGS_JSON, RunFiles, page_assets, read_json, read_jsonl

__all__ = ["ReportError", "write_clip_scores", "write_run_clip_scores", "build_report", "word_diff"]
#: right clips shown per instruction and split, beside every misjudged one
SAMPLE_RIGHT = 8
THUMB = 128


class ReportError(ValueError):
    """The folder cannot be reported on; the message says why and what to run."""


# ---- written by the run ------------------------------------------------------------------------------------

def _records(ev) -> list[dict]:
    labels = np.array([c.label for c in ev.clips], bool)
    counted = ev.counted_decisions()
    out = []
    for i, c in enumerate(ev.clips):
        p = float(ev.p_success[i])
        out.append({"clip": f"{c.split}/{c.episode_index}/{c.t}", "episode": int(c.episode_index), "t": int(c.t),
                    "frames": [int(f) for f in c.frame_indices], "label": bool(labels[i]),
                    "p1": None if np.isnan(p) else round(p, 6), "decision": bool(counted[i]),
                    "answer": ev.answers[i], "malformed": bool(ev.malformed[i]),
                    "outcome": _outcome(bool(labels[i]), bool(counted[i]))})
    return out


def _outcome(label: bool, decision: bool) -> str:
    return {(True, True): "TP", (False, True): "FP", (False, False): "TN", (True, False): "FN"}[(label, decision)]


def write_clip_scores(run_dir: str | Path, d_sub, evaluations: dict[str, dict], *, seed: int = 0) -> Path:
    """Writes ``run_dir/clip_scores.json`` and the frames of the clips the report shows.

    Args:
        run_dir: the run directory.
        d_sub: the run's :class:`~torchrl_d2r.data.PrefixClipDataset` (its frames).
        evaluations: ``{"initial": {split: Evaluation}, "best": {split: Evaluation}}``.

    Keyword Args:
        seed: picks the sample of right clips.

    Returns:
        The JSON file's path.
    """
    import cv2

    files = RunFiles(run_dir)
    frames_dir = files.frames
    frames_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    out: dict = {"instructions": {}, "splits": {}, "threshold": next(
        float(ev.threshold) for by_split in evaluations.values() for ev in by_split.values())}
    shown: dict[tuple[int, int], object] = {}
    for which, by_split in evaluations.items():
        out["instructions"][which] = next(iter(by_split.values())).instruction
        for split, ev in by_split.items():
            recs = _records(ev)
            wrong = [i for i, r in enumerate(recs) if r["outcome"] in ("FP", "FN")]
            right = [i for i, r in enumerate(recs) if r["outcome"] in ("TP", "TN")]
            sample = sorted(rng.choice(right, size=min(SAMPLE_RIGHT, len(right)), replace=False).tolist()) \
                if right else []
            for i in (*wrong, *sample):
                recs[i]["shown"] = True
                clip = ev.clips[i]
                for f, img in zip(clip.frame_indices, d_sub.frames(clip)):
                    shown[(clip.episode_index, int(f))] = img
            out["splits"].setdefault(split, {})[which] = recs
    for (episode, f), img in shown.items():
        path = frames_dir / f"{episode}_{f}.jpg"
        if not path.is_file():
            small = cv2.resize(np.ascontiguousarray(img), (THUMB, THUMB), interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(path), cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    files.clip_scores.write_text(json.dumps(out))  # compact: a record per clip, split and instruction
    return files.clip_scores


def write_run_clip_scores(run_dir: str | Path, d_sub, evaluate, initial: str, best: str) -> Path:
    """:func:`write_clip_scores` for a run's initial and best instruction on every non-empty split.

    Args:
        run_dir: the run directory.
        d_sub: the run's D_sub.
        evaluate: ``(instruction, split) -> Evaluation`` (e.g. the optimizer's :meth:`evaluate`, which reads its
            score cache, or a caller's memo of what it scored already).
        initial, best: the two instructions.
    """
    splits = [s for s in ("optimize", "test") if d_sub.split(s)]
    return write_clip_scores(run_dir, d_sub, {which: {s: evaluate(text, s) for s in splits}
                                              for which, text in (("initial", initial), ("best", best))})


# ---- the page ----------------------------------------------------------------------------------------------

def word_diff(old: str, new: str) -> str:
    """HTML of ``new`` against ``old`` word by word: removed words in ``<del>``, added ones in ``<ins>``.

    Examples:
        >>> word_diff("Say 1 if the lid is closed.", "Say 1 only if the lid is fully closed.")
        'Say 1 <ins>only</ins> if the lid is <ins>fully</ins> closed.'
    """
    a, b = old.split(), new.split()
    parts = []
    for op, i1, i2, j1, j2 in difflib.SequenceMatcher(a=a, b=b, autojunk=False).get_opcodes():
        if op == "equal":
            parts.append(html.escape(" ".join(a[i1:i2])))
            continue
        if op in ("delete", "replace"):
            parts.append(f"<del>{html.escape(' '.join(a[i1:i2]))}</del>")
        if op in ("insert", "replace"):
            parts.append(f"<ins>{html.escape(' '.join(b[j1:j2]))}</ins>")
    return " ".join(parts)


def _read_json(path: Path):
    try:
        return read_json(path)
    except (OSError, json.JSONDecodeError) as err:
        raise ReportError(f"{path}: cannot be read ({err}); the run directory is damaged.") from err


def _steps(files: RunFiles) -> dict[str, list[dict]]:
    try:  # a cut last line (a run in progress, or killed) is left out; a damaged log is an error
        return {name: read_jsonl(log) for name, log in files.step_logs().items()}
    except ValueError as err:
        raise ReportError(str(err)) from None


def _confusion_table(title: str, c: dict | None) -> str:
    if not c:
        return ""
    return (f"<table class='confusion'><caption>{html.escape(title)}</caption>"
            "<tr><th></th><th>says 1</th><th>says 0</th></tr>"
            f"<tr><th>success</th><td class='ok'>TP {c['TP']}</td><td class='bad'>FN {c['FN']}</td></tr>"
            f"<tr><th>not yet</th><td class='bad'>FP {c['FP']}</td><td class='ok'>TN {c['TN']}</td></tr>"
            f"<tr><td colspan='3'>TPR {100 * c['TPR']:.1f}% · TNR {100 * c['TNR']:.1f}%</td></tr></table>")


def _step_kind(row: dict) -> str:
    if row["step"] == 0:
        return "initial"
    if row.get("empty_proposal"):
        return "empty proposal"
    if "race" in row:
        return "rejected (raced out)"
    return "accepted" if row.get("accepted") else "rejected"


def _steps_table(name: str, rows: list[dict]) -> str:
    body = []
    for r in rows:
        c = r.get("confusion") or {}
        rates = f"{100 * c['TPR']:.1f}% / {100 * c['TNR']:.1f}%" if c else "–"
        obj = "–" if r.get("objective") is None else f"{r['objective']:.4f}"
        kind = _step_kind(r)
        parsed = "" if r.get("parsed", True) else " (unparsed reply)"
        text = html.escape(r.get("candidate") or "")
        body.append(f"<tr class='{kind.split()[0]}'><td>{r['step']}</td><td>{kind}{parsed}</td><td>{obj}</td>"
                    f"<td>{rates}</td><td class='instr'>{text}</td></tr>")
    return (f"<details><summary>{html.escape(name)}: {len(rows) - 1} proposals, "
            f"{sum(_step_kind(r) == 'accepted' for r in rows)} accepted</summary>"
            "<table class='steps'><tr><th>step</th><th>proposal</th><th>objective</th><th>TPR / TNR</th>"
            f"<th>instruction</th></tr>{''.join(body)}</table></details>")


def _accepted_history(rows: list[dict]) -> str:
    items, previous = [], None
    for r in rows:
        if not r.get("accepted"):
            continue
        text = r["candidate"]
        shown = html.escape(text) if previous is None else word_diff(previous, text)
        label = "initial" if r["step"] == 0 else f"step {r['step']}"
        items.append(f"<li><b>{label}</b> (objective {r['objective']:.4f}): <span class='diff'>{shown}</span></li>")
        previous = text
    return f"<ol class='history'>{''.join(items)}</ol>"


def _gallery(records: list[dict], frames_rel: str, *, which: str, split: str) -> str:
    shown = [r for r in records if r.get("shown")]
    wrong = sorted((r for r in shown if r["outcome"] in ("FP", "FN")), key=lambda r: (r["outcome"] != "FP",
                                                                                    r["episode"], r["t"]))
    right = [r for r in shown if r["outcome"] in ("TP", "TN")]
    cards = []
    for kind, group in (("misjudged", wrong), ("right", right)):
        for r in group:
            imgs = "".join(f"<img src='{frames_rel}/{r['episode']}_{f}.jpg' alt='frame {f}' width='{THUMB // 2 + 32}'>"
                           for f in r["frames"])
            answer = r["answer"]
            shown_answer = ("<span class='malformed'>malformed: " + html.escape(repr(answer)) + "</span>"
                            if r["malformed"] else html.escape(str(answer)))
            p1 = "–" if r["p1"] is None else f"{r['p1']:.3f}"
            cards.append(f"<div class='card {r['outcome']}' data-kind='{kind}' data-clip='{r['clip']}' "
                         f"data-which='{which}' data-split='{split}'><div class='frames'>{imgs}</div>"
                         f"<div class='meta'><b>{r['outcome']}</b> · GT {'success' if r['label'] else 'not yet'} · "
                         f"P(\"1\") {p1} · answer {shown_answer} · demo {r['episode']}, frame {r['t']}</div></div>")
    n_fp = sum(r["outcome"] == "FP" for r in records)
    n_fn = sum(r["outcome"] == "FN" for r in records)
    return (f"<h3>{html.escape(which)} instruction, {split} split: {n_fp} false positives, {n_fn} false negatives"
            f" (of {len(records)} clips), then {len(right)} right ones</h3><div class='gallery'>{''.join(cards)}"
            "</div>")


_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;max-width:1200px;color:#222}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:4px;margin-top:32px}
.banner{background:#fff3cd;border:1px solid #e0c36a;padding:8px 12px;margin:12px 0}
table{border-collapse:collapse;margin:8px 16px 8px 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:.9em}
table.confusion{display:inline-table}caption{font-weight:bold;padding:4px}
td.ok{background:#e6f4ea}td.bad{background:#fde8e8}
tr.accepted td{background:#e6f4ea}tr.initial td{background:#eef}td.instr{max-width:640px}
ins{background:#c8f0c8;text-decoration:none}del{background:#f7c6c6}
.gallery{display:flex;flex-wrap:wrap;gap:10px}.card{border:2px solid #ccc;padding:4px;border-radius:4px}
.card.FP,.card.FN{border-color:#d33}.card.TP,.card.TN{border-color:#3a3}.frames img{margin-right:2px}
.meta{font-size:.8em;max-width:520px}.malformed{color:#b00;font-weight:bold}
pre{background:#f6f6f6;padding:8px;white-space:pre-wrap}
"""


def plot_steps(steps: dict[str, list[dict]], path: Path) -> Path:
    """Per run, every proposal's objective, TPR and TNR by step (fully scored candidates; raced-out ones at the
    step's incumbent with an x, as they were stopped below it), accepted ones filled, with the incumbent's line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8), sharex=True)
    for k, (name, rows) in enumerate(steps.items()):
        color = f"C{k % 10}"
        x = [r["step"] for r in rows]
        axes[0].plot(x, [r.get("incumbent_objective", r.get("objective")) for r in rows], color=color, lw=1.5,
                     label=f"{name}: incumbent")
        for ax, key in zip(axes, ("objective", "TPR", "TNR")):
            for r in rows:
                c = r.get("confusion") or {}
                value = r.get("objective") if key == "objective" else c.get(key)
                if value is None:
                    if key == "objective" and "race" in r:
                        ax.plot(r["step"], r.get("incumbent_objective", 0.0), "x", color="tab:red", ms=5)
                    continue
                accepted = bool(r.get("accepted"))
                ax.plot(r["step"], value, "o", color=color, ms=6 if accepted else 4,
                        mfc=color if accepted else "none", alpha=1.0 if accepted else 0.6)
    for ax, title in zip(axes, ("objective TNR + λ·TPR", "TPR", "TNR")):
        ax.set_title(f"{title}: ● accepted, ○ rejected" + (", x raced out" if title.startswith("obj") else ""),
                     fontsize=9)
        ax.set_xlabel("step")
        ax.set_ylim(-0.03, 1.05)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def build_report(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Writes the run's HTML page (default ``run_dir/report.html``) and returns its path.

    Raises:
        ReportError: ``run_dir`` is not a ``d2r optimize`` run directory, or a finished run has no clip scores
            (a run from before they were written: ``d2r evaluate --run RUN --report`` writes them).
    """
    run_dir = Path(run_dir)
    run = RunFiles(run_dir)
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: no such folder; give a `d2r optimize --out` run directory.")
    if not run.settings.is_file():
        raise ReportError(f"{run_dir} is not a d2r optimize run directory (it has no {SETTINGS_JSON}); give the "
                          "folder passed to `d2r optimize --out`.")
    out = Path(out) if out is not None else run.report
    out.parent.mkdir(parents=True, exist_ok=True)
    files = page_assets(out)
    files.mkdir(exist_ok=True)
    settings = _read_json(run.settings)
    run_data = RunData.load(run_dir)  # a run from before runs recorded their split has none
    data = run_data.as_json() if run_data is not None else {}
    steps = _steps(run)
    finished = run.best.is_file()
    best = read_best(run_dir) if finished else None
    scores = _read_json(run.clip_scores) if run.clip_scores.is_file() else None
    if finished and scores is None:
        raise ReportError(f"{run_dir} has no per-clip scores ({CLIP_SCORES}): it was written before runs kept "
                          f"them, or with a damaged folder. Score it with `d2r evaluate --run {run_dir} --demos "
                          f"{data.get('demos', 'DEMOS')} --critic CRITIC --report` (the run's score cache answers "
                          "what it scored already).")
    lam = settings["settings"].get("lam", 0.01)
    parts = [f"<h1>Demo2Reward run {html.escape(run_dir.name)}</h1>"]
    total = settings["settings"]["steps"]
    if not finished:
        state = ("is in progress" if RunDirectoryLock.is_held(run_dir)
                 else "stopped before it finished (rerun the same `d2r optimize` command to resume it)")
        logged = ", ".join(f"{name}: step {rows[-1]['step'] if rows else 0} of {total}"
                           for name, rows in steps.items()) or "no step logged yet"
        parts.append(f"<div class='banner' id='in-progress'>This run {state}: {html.escape(logged)}. The confusion "
                     "matrices and galleries appear once it has finished.</div>")
    if any(steps.values()):
        png = plot_steps(steps, files / "steps.png")
        parts.append("<h2>Objective, TPR and TNR per step</h2>"
                     f"<img src='{os.path.relpath(png, out.parent)}' alt='objective, TPR and TNR per step' "
                     f"width='1100'><p>λ = {lam}; each run's proposals, step by step, in the tables below.</p>")
        parts.append("".join(_steps_table(name, rows) for name, rows in steps.items()))
        parts.append("<h2>Accepted instructions</h2>" + "".join(
            f"<h3>{html.escape(name)}</h3>{_accepted_history(rows)}" for name, rows in steps.items()))
    if best is not None:
        init = best["initial"]
        parts.append(f"<h2>Before and after</h2><p>Best run {html.escape(str(best['best_run']))}, objective "
                     f"{best['objective']:.4f} (initial {init['objective']:.4f}).</p>")
        parts.append(_confusion_table("initial, optimization set", init["confusion"])
                     + _confusion_table("best, optimization set", best["confusion"])
                     + _confusion_table("initial, held-out set", init.get("test_confusion"))
                     + _confusion_table("best, held-out set", best.get("test_confusion")))
        parts.append(f"<p><b>Best instruction:</b> {html.escape(best['instruction'])}</p>")
    if scores is not None and finished:
        threshold = float(scores.get("threshold", 0.5))  # runs from before it was recorded decided at 0.5
        png = plot_clip_scores(scores["splits"], files / "clip_scores.png", threshold=threshold)
        parts.append("<h2>ROC and P(\"1\") per clip</h2>"
                     f"<img src='{os.path.relpath(png, out.parent)}' alt='ROC curves and P(1) per clip' width='900'>"
                     f"<p>Per split, the ROC curve of P(\"1\") for the initial and the best instruction (the dot: "
                     f"the decision at the threshold {threshold:g}) and every clip's P(\"1\") by its label.</p>")
        frames_rel = os.path.relpath(run.frames, out.parent)
        parts.append("<h2>What the critic gets wrong</h2><p>Each card: the frames the critic saw (the clip's last "
                     "frame on the right), its answer and P(\"1\"), the ground truth, and the demo and frame. "
                     "Misjudged clips first (false positives, then false negatives), then a sample of right ones."
                     "</p>")
        for which in ("best", "initial"):
            for split, by in scores["splits"].items():
                if which in by:
                    parts.append(_gallery(by[which], frames_rel, which=which, split=split))
    meta = {"critic": settings.get("critic"), "meta-critics": settings.get("meta_critics"),
            "D_sub": settings.get("d_sub"), "demo episodes": settings.get("demo_episodes"),
            "answer rule": settings.get("answer_rule"), "settings": settings.get("settings"), "data": data}
    parts.append("<h2>Settings</h2><pre>" + html.escape(json.dumps(meta, indent=2)) + "</pre>")
    warn = run.warnings
    text = warn.read_text().strip() if warn.is_file() else ""
    parts.append("<h2>Warnings the run printed</h2><pre id='warnings'>"
                 + (html.escape(text) if text else "none") + "</pre>")
    page = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Demo2Reward run "
            f"{html.escape(run_dir.name)}</title><style>{_CSS}</style></head><body>{''.join(parts)}</body></html>")
    out.write_text(page)
    return out
