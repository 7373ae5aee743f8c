"""The work of ``d2r optimize`` and ``d2r evaluate`` once their inputs are built: run, write the run directory's
files, return what a caller prints.

A Python user who has a critic, meta-critics and D_sub calls these directly; the CLI only builds those from its
flags (:func:`torchrl_d2r.data.load_d_sub`, :func:`torchrl_d2r.vlm.make_backend`) and prints what comes back.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_d2r.critics.best_json import read_best
from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClipDataset
from torchrl_d2r.optim.demo2reward import Demo2RewardOptimizer, OptimizationResult, OptimizerSettings
from torchrl_d2r.optim.evaluate import Evaluation, SplitEvaluations, evaluate_instruction, evaluate_splits
from torchrl_d2r.optim.plots import write_run_plots
from torchrl_d2r.optim.report import write_run_clip_scores
from torchrl_d2r.optim.run_data import RunData
from torchrl_d2r.optim.run_lock import RunDirectoryLock
from torchrl_d2r.run_files import RunFiles, append_jsonl, tee_warnings
from torchrl_d2r.vlm.base import backend_counters
from torchrl_d2r.vlm.score_cache import CachedVLM


@dataclass
class OptimizationRun:
    """A finished :func:`optimize_on_demos`: the optimizer (its run directory, critic and counters), its result
    and the plots it wrote."""

    optimizer: Demo2RewardOptimizer
    result: OptimizationResult
    plots: list[Path] = field(default_factory=list)


def optimize_on_demos(
    critic: VLMSuccessDetector,
    meta_critics: Sequence,
    d_sub: PrefixClipDataset,
    initial_instruction: str,
    out: str | Path,
    *,
    settings: OptimizerSettings | None = None,
    run_data: RunData | None = None,
    lock: RunDirectoryLock | None = None,
    racing: bool = True,
    score_cache: bool = True,
    parallel_runs: int = 1,
) -> OptimizationRun:
    """Demo2Reward on ``d_sub`` into the run directory ``out``, then the run's plots and clip scores.

    The run's warnings are also written to its ``warnings.log``; ``run_data`` (what the run was built from) is
    saved once the optimizer has accepted the directory (a new one, or one whose run it resumes).

    Args:
        critic: the critic whose instruction is optimized.
        meta_critics: one backend (or proposer) per restart group, as :class:`Demo2RewardOptimizer` takes.
        d_sub: the prefix clips of the demos.
        initial_instruction: the instruction the runs start from.
        out: the run directory.

    Keyword Args:
        settings: the optimizer's settings.
        run_data: the demos' record (:class:`~torchrl_d2r.optim.run_data.RunData`), saved into ``out``.
        lock: the directory's lock when the caller took it first (before loading models, as ``d2r optimize``).
        racing, score_cache, parallel_runs: as :class:`Demo2RewardOptimizer`.

    Examples:
        >>> run = optimize_on_demos(critic, [meta], d_sub, "Is the drawer open?", "runs/drawer")  # doctest: +SKIP
        >>> run.result.instruction, run.result.confusion["TNR"]  # doctest: +SKIP
    """
    opt = Demo2RewardOptimizer(critic, list(meta_critics), d_sub, initial_instruction, out, settings=settings,
                               racing=racing, score_cache=score_cache, parallel_runs=parallel_runs)
    with tee_warnings(opt.files.warnings):
        result = opt.run(lock=lock)
    if run_data is not None:
        run_data.save(out)
    plots = write_run_plots(opt, result)
    write_run_clip_scores(out, d_sub, lambda instruction, split: opt.evaluate(instruction, split),
                          result.initial["instruction"], result.instruction)
    return OptimizationRun(opt, result, plots)


@dataclass
class DemoEvaluation:
    """A finished :func:`evaluate_on_demos`: the splits' evaluations and the JSON record (``d2r evaluate
    --json``; also appended to the run's ``evaluations.jsonl``)."""

    result: SplitEvaluations
    record: dict


def evaluate_on_demos(
    critic: VLMSuccessDetector,
    d_sub: PrefixClipDataset,
    instruction: str,
    *,
    run: str | Path | None = None,
    lam: float = 0.01,
    threshold: str | None = None,
    chunk: int = 64,
    progress: bool = False,
    on_split: Callable[[str, Evaluation], None] | None = None,
) -> DemoEvaluation:
    """Scores ``instruction`` on every split of ``d_sub`` (:func:`~torchrl_d2r.optim.evaluate_splits`); with
    ``run``, on that optimization run's score cache, logged to its ``evaluations.jsonl``, and with the clip scores
    of its initial and this instruction written for its report.

    Args:
        critic: the critic; with ``run``, its backend is wrapped in the run's score cache (nothing scored twice).
        d_sub: the prefix clips.
        instruction: the instruction scored.

    Keyword Args:
        run: an optimization run's directory, or ``None``.
        lam, threshold, chunk, progress, on_split: as :func:`~torchrl_d2r.optim.evaluate_splits`.

    Raises:
        what scoring raises (a split that cannot be scored); the backend's counters, the first thing to look at
        then, are still :func:`~torchrl_d2r.vlm.base.backend_counters` of ``critic.backend``.

    Examples:
        >>> ev = evaluate_on_demos(critic, d_sub, "Is the drawer open?", threshold="auto")  # doctest: +SKIP
        >>> ev.record["optimize"]["roc_auc"], ev.result.threshold.tau  # doctest: +SKIP
    """
    files = RunFiles(run) if run is not None else None
    if files is not None and files.score_cache.is_file():
        critic.backend = CachedVLM(critic.backend, files.score_cache)
    record = {"instruction": instruction, "critic": critic.backend.name,
              "demo_episodes": [d.episode_index for d in d_sub.demos], "answer_rule": critic.answer_rule.as_dict()}
    result = evaluate_splits(critic, d_sub, instruction, lam=lam, progress=progress, on_split=on_split,
                             threshold=threshold, chunk=chunk)
    record.update(result.report())
    record["backend"] = backend_counters(critic.backend)
    record["scores_from_cache"] = getattr(critic.backend.stats, "cache_hits", 0)
    if files is not None:
        append_jsonl(files.evaluations, record)
        scored = {(instruction, split): ev for split, ev in result.evaluations.items()}

        def evaluate(text: str, split: str) -> Evaluation:
            if (text, split) not in scored:  # the initial instruction (this one was scored above)
                scored[(text, split)] = evaluate_instruction(critic, d_sub, text, split, chunk=chunk)
            return scored[(text, split)]

        write_run_clip_scores(run, d_sub, evaluate, read_best(run)["initial"]["instruction"], instruction)
    return DemoEvaluation(result, record)
