"""The ``d2r`` command line: it parses, calls the library and prints.

Each command imports the library modules it uses inside its own function, so ``d2r --help`` and a command's
argument errors answer without loading torch, the simulators or a model."""
from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path
from collections.abc import Sequence
from typing import NamedTuple

from torchrl_d2r import __version__

__all__ = ["main", "build_parser"]


# ---- numeric flags: checked when parsed, so a bad value stops before any work (argparse names the flag) ----
def _int_at_least(low: int):
    """An argparse ``type``: an integer ``>= low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"  # what argparse shows for a value it cannot convert
    return parse


def _threshold(text: str) -> float | str:
    """``--threshold``: a number in [0, 1], or ``auto``."""
    return "auto" if text == "auto" else _number(0.0, 1.0)(text)


def _number(low: float | None = None, high: float | None = None, *, low_open: bool = False):
    """An argparse ``type``: a float in ``[low, high]`` (``(low, high]`` with ``low_open``; no bound where
    ``None``; never NaN)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if value != value:
            raise argparse.ArgumentTypeError(f"must be a number, got {text}")
        too_low = low is not None and (value <= low if low_open else value < low)
        if too_low or (high is not None and value > high):
            bounds = " and ".join(([f"{'>' if low_open else '>='} {low:g}"] if low is not None else [])
                                  + ([f"<= {high:g}"] if high is not None else []))
            raise argparse.ArgumentTypeError(f"must be {bounds}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


_POSITIVE = _int_at_least(1)
_NON_NEGATIVE = _int_at_least(0)


# ---- the library's words, the command's flags ----
class _Flag(NamedTuple):
    """How a command spells a library parameter."""

    flag: str  #: ``--num-demos``
    takes_value: bool  #: ``False``: a switch (``--real-robot``)
    inverted: bool = False  #: a switch that sets the parameter ``False`` (``--raw-labels``)


#: Library parameters whose flag has another name (``load_d_sub(alignment=...)`` is ``--label-alignment``).
_PARAMETER_ALIASES = {"alignment": "label_alignment"}
#: ... and switches that turn a parameter off (``success_once_is_enough=False`` is ``--raw-labels``).
_INVERTED_ALIASES = {"success_once_is_enough": "raw_labels"}


def _parameter_flags(parser: argparse.ArgumentParser) -> dict[str, _Flag]:
    """A subcommand's parameter names -> how it spells them: every option's ``dest`` (``num_demos`` ->
    ``--num-demos``) and the aliases (:data:`_PARAMETER_ALIASES`, :data:`_INVERTED_ALIASES`) whose flag the
    command has."""
    flags = {a.dest: _Flag(max(a.option_strings, key=len), a.nargs != 0)
             for a in parser._actions if a.option_strings and a.dest != "help"}  # argparse has no public list
    return (flags | {alias: flags[dest] for alias, dest in _PARAMETER_ALIASES.items() if dest in flags}
            | {alias: flags[dest]._replace(inverted=True) for alias, dest in _INVERTED_ALIASES.items()
               if dest in flags})


def _as_flags(text: str, flags: dict[str, _Flag]) -> str:
    """A library message with its parameters as the command's flags. The library names a parameter as
    ``name=VALUE`` or `` `name` `` (docs/architecture.md, "Errors"); only names of the command's own parameters
    are rewritten, so other text is left alone.

    Examples:
        >>> flags = {"num_demos": _Flag("--num-demos", True), "keep_failures": _Flag("--keep-failures", False),
        ...          "success_once_is_enough": _Flag("--raw-labels", False, inverted=True)}
        >>> _as_flags("num_demos=5: 3 episodes; pass `num_demos` between 1 and 3, or keep_failures=True", flags)
        '--num-demos 5: 3 episodes; pass --num-demos between 1 and 3, or --keep-failures'
        >>> _as_flags("keep_failures=False, my_num_demos=2, success_once_is_enough=False", flags)
        'no --keep-failures, my_num_demos=2, --raw-labels'
    """
    if not flags:
        return text
    names = "|".join(sorted(map(re.escape, flags), key=len, reverse=True))

    def assigned(m: re.Match) -> str:
        flag, takes_value, inverted = flags[m[1]]
        if takes_value:
            return f"{flag} {m[2] or ''}"
        return flag if (m[2] == "False") == inverted else f"no {flag}"

    text = re.sub(rf"`({names})`", lambda m: flags[m[1]][0], text)
    return re.sub(rf"(?<![\w.-])({names})=(True\b|False\b)?", assigned, text)


def _cache_size(text: str) -> int | str:
    """An argparse ``type``: ``auto`` or an integer >= 0 (a cache size)."""
    return "auto" if text.strip().lower() == "auto" else _NON_NEGATIVE(text)


def _port(text: str) -> int:
    value = _NON_NEGATIVE(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port, 0 to 65535, got {value}")
    return value


def _prepare_out(out: str, overwrite: bool) -> None:
    """Checks ``--out`` before any work starts; removes an existing LeRobot dataset there if asked, never
    anything else. An empty folder counts as free."""
    path = Path(out)
    if path.is_dir() and not any(path.iterdir()):
        path.rmdir()
    if not path.exists():
        return
    if not overwrite:
        raise FileExistsError(f"--out {path} already exists. Pass --overwrite to replace the dataset there, or "
                              "choose another --out.")
    if not (path / "meta" / "info.json").is_file():
        raise FileExistsError(f"{path} exists and is not a LeRobot dataset; --overwrite only replaces datasets.")
    shutil.rmtree(path)


def _cmd_collect(args: argparse.Namespace) -> int:
    from torchrl_d2r.data import collect_scripted_demos

    _prepare_out(args.out, args.overwrite)

    result = collect_scripted_demos(
        args.task,
        args.episodes,
        args.out,
        seed=args.seed,
        max_steps=args.max_steps,
        policy_pixels=args.policy_pixels,
        policy_size=args.policy_size,
        critic_size=args.critic_size,
        keep_failures=args.keep_failures,
        max_attempts=args.max_attempts,
        shadows=not args.no_shadows,
        render=args.render,
    )
    print(
        f"wrote {result.accepted} demos of {args.task} to {result.path} "
        f"({result.rejected} of {result.attempts} rolled-out episodes rejected: last frame not a success)"
    )
    return 0


def _cmd_convert_robomimic(args: argparse.Namespace) -> int:
    from torchrl_d2r.data.robomimic import convert_robomimic

    _prepare_out(args.out, args.overwrite)

    result = convert_robomimic(
        args.file,
        args.out,
        critic_camera=args.critic_camera,
        critic_size=args.critic_size,
        policy_camera=args.policy_camera,
        policy_size=args.policy_size,
        max_demos=args.max_demos,
        shadows=not args.no_shadows,
    )
    print(f"wrote {result.accepted} demos from {args.file} to {result.path}")
    return 0


def _cmd_tiny_vlm(args: argparse.Namespace) -> int:
    if args.calibrate_on is not None and not args.in_format:
        raise SystemExit("d2r tiny-vlm: --calibrate-on DEMOS calibrates the in-format readout; add --in-format.")
    if args.calibrate_on is not None:
        from torchrl_d2r.optim.tiny_critic import build_tiny_model_calibrated_on

        path = build_tiny_model_calibrated_on(args.calibrate_on, args.out, seed=args.seed,
                                              head_dim=args.head_dim)["path"]
    elif args.in_format:
        from torchrl_d2r.critics.tiny_in_format import build_in_format_tiny_model

        path = build_in_format_tiny_model(args.out, seed=args.seed, head_dim=args.head_dim)["path"]
    else:
        from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl

        path = build_tiny_qwen3_vl(args.out, seed=args.seed, head_dim=args.head_dim)
    what = (" that answers the critic prompt with \"0\" or \"1\"" + (f" (P(\"1\") centred on {args.calibrate_on})"
                                                                    if args.calibrate_on is not None else "")
            if args.in_format else "")
    print(f"wrote a tiny Qwen3-VL with RANDOM WEIGHTS{what} to {path} (real architecture and processor; its "
          "decisions are meaningless: for smoke runs and tests only)")
    return 0


def _cmd_serve(args: argparse.Namespace) -> int:
    import torch

    from torchrl_d2r.vlm.server import make_server
    from torchrl_d2r.vlm.transformers_backend import TransformersVLM

    torch.set_num_threads(args.threads)
    backend = TransformersVLM(args.model, device=args.device)
    server = make_server(backend, host=args.host, port=args.port, model_name=args.served_model_name)
    host, port = server.server_address[:2]
    print(f"serving {backend.name} on http://{host}:{port}/v1", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


def _load_d_sub(args: argparse.Namespace):
    """D_sub and the task instruction from ``--demos`` and the D_sub flags (:func:`torchrl_d2r.data.load_d_sub`),
    and what ``d2r optimize`` records of them (:class:`~torchrl_d2r.optim.run_data.RunData`)."""
    from torchrl_d2r.data import load_d_sub
    from torchrl_d2r.optim.run_data import RunData

    sel = load_d_sub(args.demos, camera=args.camera, episodes=args.episodes, first_demo=args.first_demo,
                     num_demos=args.num_demos, num_test=args.num_test, task_description=args.task_description,
                     success_key=args.success_key, success_last_k=args.success_last_k,
                     success_reward_above=args.success_reward_above, frame_size=args.frame_size,
                     frame_stride=args.frame_stride, success_once_is_enough=not args.raw_labels,
                     alignment=args.label_alignment)
    for note in sel.notes:
        print(_as_flags(note, args.parameter_flags))
    print(_as_flags(sel.summary, args.parameter_flags))
    return sel, RunData.from_selection(args.demos, sel, _run_settings(args))


def _run_settings(args: argparse.Namespace) -> dict:
    """The command's flags with the run's recorded settings (:data:`~torchrl_d2r.optim.run_data.RUN_SETTINGS`)
    under their parameters' names (``--label-alignment`` is ``alignment``, ``--raw-labels`` is
    ``success_once_is_enough=False``)."""
    return vars(args) | {"alignment": args.label_alignment, "success_once_is_enough": not args.raw_labels}


def _dsub_defaults() -> dict:
    """The defaults of the run's recorded settings (:data:`~torchrl_d2r.optim.run_data.RUN_SETTINGS`), from the
    parser's own definitions (:func:`_add_dsub_args`): ``evaluate --run`` counts a flag whose value is its default
    as not given (so ``--frame-size 224``, the default, reuses the run's frame size without a word)."""
    from torchrl_d2r.optim.run_data import RUN_SETTINGS

    p = argparse.ArgumentParser(add_help=False)
    _add_dsub_args(p)
    defaults = _run_settings(argparse.Namespace(**{a.dest: p.get_default(a.dest) for a in p._actions}))
    return {name: defaults[name] for name in RUN_SETTINGS}


def _reuse_run_data(args: argparse.Namespace) -> None:
    """``d2r evaluate --run RUN``: every D_sub and decision setting not given comes from RUN/data.json; one
    given with another value, or other ``--demos``, is an error naming the flag. A run written before data.json
    existed: the command's own flags, with a NOTE."""
    from torchrl_d2r.optim.run_data import RunData
    from torchrl_d2r.run_files import DATA_JSON, SETTINGS_JSON, RunFiles

    data = RunData.load(args.run)
    if data is None:
        print(f"NOTE: {args.run} has no {DATA_JSON} (a run from before d2r recorded its split): D_sub and the "
              f"decision settings come from this command's flags, which must match the run's (its {SETTINGS_JSON} "
              "lists its demo_episodes).")
        return
    source = RunFiles(args.run).data
    run = data.settings_for(_run_settings(args), _dsub_defaults(), source=source)
    vars(args).update(run, label_alignment=run["alignment"], raw_labels=run["success_once_is_enough"] is False)
    print(_as_flags(data.describe(source), args.parameter_flags))


def _instruction(text: str | None, task: str, args: argparse.Namespace, *,
                 dataset_task: str | None = None) -> str | None:
    """An instruction argument: ``generic`` (the paper's initial one), or any spec the library's one resolver
    reads (:func:`~torchrl_d2r.critics.presets.resolve_instruction`: ``preset:NAME``, ``run:PATH``, the text)."""
    from torchrl_d2r.critics import generic_instruction
    from torchrl_d2r.critics.presets import PRESET_PREFIX, get_preset, resolve_instruction

    if text == "generic":
        return generic_instruction(task, real_robot=args.real_robot)
    if text is not None and text.startswith(PRESET_PREFIX):
        p = get_preset(text)
        if dataset_task and dataset_task != p.task:
            print(f"NOTE: preset {p.name!r} was discovered for {p.task}, but these demos are {dataset_task}.")
    return resolve_instruction(text)


def _cmd_presets(args: argparse.Namespace) -> int:
    from torchrl_d2r.critics.presets import get_preset, list_presets

    if args.name:
        p = get_preset(args.name)
        print(f"{p.name}  ({p.paper_task}, {p.which}; the paper's supplementary \"Discovered Instructions\")")
        print(p.text)
        return 0
    rows = [(p.name, p.paper_task, p.which, p.first_words) for p in list_presets()]
    width = max(len(r[0]) for r in rows) + 2
    print(f"{'preset':<{width}}{'task (paper)':<20}{'which':<30}first words")
    for name, task, which, words in rows:
        print(f"{name:<{width}}{task:<20}{which:<30}{words}")
    print("use as --instruction preset:NAME (evaluate), --initial-instruction preset:NAME (optimize), "
          "reward.instruction=preset:NAME (recipes); `d2r presets NAME` prints the full text")
    return 0


def _is_url(spec: str) -> bool:
    return spec.startswith(("http://", "https://"))


def _backend(args: argparse.Namespace, spec: str, **in_process):
    """A backend for ``--critic`` / ``--meta``: server flags for URLs, ``in_process`` settings otherwise."""
    from torchrl_d2r.vlm import make_backend

    if _is_url(spec):
        return make_backend(spec, timeout=args.timeout, generate_timeout=args.generate_timeout,
                            retries=args.retries, concurrency=args.concurrency, deadline=args.deadline,
                            label_logprobs=args.label_logprobs, constrain_answer=args.constrain_answer)
    return make_backend(spec, **in_process)


def _meta_backend(args: argparse.Namespace, spec: str, critic, dataset_task: str | None):
    """A ``--meta``: the critic's own backend when it names the critic's model, ``preset-edits`` (the no-LLM
    ablation, :class:`~torchrl_d2r.optim.preset_edits.PresetEditProposer`, with the demos' task's presets), or a
    model or server of its own."""
    from torchrl_d2r.optim.preset_edits import PRESET_EDITS, PresetEditProposer

    if spec == PRESET_EDITS:
        return PresetEditProposer(task=dataset_task)
    return critic.backend if spec == args.critic else _backend(args, spec)


def _critic(args: argparse.Namespace):
    import torch

    from torchrl_d2r.critics import VLMSuccessDetector

    torch.set_num_threads(args.threads)
    backend = _backend(args, args.critic, shared_prefix=not args.no_shared_prefix,
                       prefix_cache_size=args.prefix_cache, vision_cache_size=args.vision_cache,
                       cache_memory_gib=args.cache_memory)
    if args.threshold == "auto" and args.command != "evaluate":
        raise ValueError(f"threshold='auto' is chosen by d2r evaluate on the optimization split; {args.command} "
                         "takes a number (e.g. the threshold an evaluation chose).")
    threshold = 0.5 if args.threshold == "auto" else args.threshold  # evaluate decides it after scoring
    return VLMSuccessDetector(backend, real_robot=args.real_robot, threshold=threshold,
                              answer_rule=_answer_rule(args))


def _answer_rule(args: argparse.Namespace):
    from torchrl_d2r.vlm import AnswerRule

    return AnswerRule(args.answer_rule, min_mass=args.min_answer_mass)


def _print_backend(backend) -> dict:
    """The critic backend's malformed-answer, retry and unscored counts (printed after every evaluate/optimize),
    of a backend or as already counted (:func:`~torchrl_d2r.vlm.base.backend_counters`)."""
    from torchrl_d2r.vlm.base import backend_counters

    c = backend if isinstance(backend, dict) else backend_counters(backend)
    print(f"critic backend: {c['malformed']} answers other than \"0\"/\"1\" (before the answer rule), "
          f"{c['retries']} retries, {c['unscored']} unscored, "
          f"{c['queries_scored']} scored, {c['cache_hits']} from the score cache"
          + (f"; P(\"1\") read from {LABEL_PATHS.get(c['label_path'], c['label_path'])}" if c["label_path"] else ""))
    return c


#: what :attr:`~torchrl_d2r.vlm.VLMBackend.label_path` means, as printed
LABEL_PATHS = {"logits": "the answer's logits (in process)", "ids": "the label tokens' own log-probs (server)",
               "top": "the server's top alternatives (a digit outside them is unscored)"}


def _clip_chunk(backend) -> int:
    """Clips per scoring call for ``d2r evaluate``: small, so progress moves per clip, but at least one round of
    a server client's concurrent requests."""
    inner = getattr(backend, "backend", backend)  # a CachedVLM wraps the backend it caches
    return max(8, int(getattr(inner, "concurrency", 8)))


def _random_weights_notice(*backends) -> None:
    if any(getattr(b, "random_weights", False) for b in backends):
        print("NOTE: a tiny RANDOM-WEIGHT model is in use: the numbers below exercise the pipeline and mean "
              "nothing. Pass --critic/--meta Qwen/Qwen3-VL-8B-Instruct (or a vLLM URL) for the real job.")


def _print_confusion(title: str, c: dict) -> None:
    print(f"{title}: TPR {100 * c['TPR']:.1f}%  TNR {100 * c['TNR']:.1f}%  FPR {100 * c['FPR']:.1f}%  "
          f"FNR {100 * c['FNR']:.1f}%  (TP {c['TP']}, FP {c['FP']}, TN {c['TN']}, FN {c['FN']})")


def _cmd_optimize(args: argparse.Namespace) -> int:
    from torchrl_d2r.optim.run_lock import RunDirectoryLock

    with RunDirectoryLock(args.out) as lock:  # first: a directory another run holds is refused before any load
        return _optimize(args, lock)


def _optimize(args: argparse.Namespace, lock) -> int:
    from torchrl_d2r.optim import OptimizerSettings
    from torchrl_d2r.optim.workflows import optimize_on_demos
    from torchrl_d2r.vlm import SamplingParams

    sel, run_data = _load_d_sub(args)
    d_sub, task = sel.d_sub, sel.task
    run_data.save(args.out, check_only=True)  # a resumed run on other demos or settings stops before any work
    critic = _critic(args)
    metas = [_meta_backend(args, m, critic, sel.dataset_task) for m in args.meta]
    _random_weights_notice(critic.backend, *metas)
    print(d_sub)
    settings = OptimizerSettings(
        steps=args.steps, restarts=args.restarts, lam=args.lam, seed=args.seed, select_by=args.select_by,
        reference=args.reference, real_robot=args.real_robot,
        sampling=SamplingParams(max_new_tokens=args.max_new_tokens, temperature=1.3, top_p=0.97, top_k=50),
    )
    initial = _instruction(args.initial_instruction or "generic", task, args, dataset_task=sel.dataset_task)
    done = optimize_on_demos(critic, metas, d_sub, initial, args.out, settings=settings, run_data=run_data,
                             lock=lock, racing=not args.no_racing, score_cache=not args.no_score_cache,
                             parallel_runs=args.parallel_runs)
    opt, result, plots = done.optimizer, done.result, done.plots
    _print_confusion("before (optimization set)", result.initial["confusion"])
    _print_confusion("after  (optimization set)", result.confusion)
    if result.test_confusion is not None:
        _print_confusion("before (held-out test)  ", result.initial["test_confusion"])
        _print_confusion("after  (held-out test)  ", result.test_confusion)
    counts = result.proposal_counts
    print(f"meta-critic proposals: {counts['proposals']}, {counts['parsed']} parsed, {counts['accepted']} accepted "
          "(improved their run's "
          f"objective); the best instruction is "
          + ("the initial one (none improved it)" if result.instruction == result.initial["instruction"]
             else f"{result.best_run}'s best accepted proposal"))
    if result.degenerate:
        print("WARNING: the best instruction never says 1 on the demos (TPR = 0): a degenerate always-0 prompt.")
    if result.all_proposals_unparsed:
        print("WARNING: not one meta-critic reply had a 'Final Instruction:' line (every proposal failed to parse; "
              "each was read from its first line, as the official code does). Check --meta and --max-new-tokens.")
    rule = result.answer_rule["mode"]
    print(f"malformed critic answers ({rule} rule): best instruction {result.malformed.get('optimize', 0)} "
          + (f"(+{result.malformed['test']} held-out) " if "test" in result.malformed else "")
          + "; per run " + ", ".join(f"{r.run} {r.malformed_answers}" for r in result.runs)
          + f"; empty proposals skipped {sum(r.empty_proposals for r in result.runs)}")
    _print_backend(opt.critic.backend)  # the score cache's wrapper: its hits and the backend's own counts
    print(f"best instruction ({result.best_run}, objective {result.objective:.4f}):\n{result.instruction}")
    print(f"wrote {opt.files.best} and plots {', '.join(str(p) for p in plots)}")
    _finish_report(args.out, write=args.report)
    return 0


def _finish_report(run_dir, *, write: bool) -> None:
    if write:
        from torchrl_d2r.optim.report import build_report

        print(f"wrote the run's report {build_report(run_dir)}")
    else:
        print(f"see what the critic gets wrong: d2r report {run_dir}  (or pass --report)")


def _cmd_report(args: argparse.Namespace) -> int:
    import time

    from torchrl_d2r.optim.report import build_report
    from torchrl_d2r.run_files import RunFiles, page_assets

    start = time.perf_counter()
    run = RunFiles(args.run)
    if not run.settings.is_file():
        from torchrl_d2r.rl.report import build_rl_report, find_rl_run

        if find_rl_run(args.run) is not None:  # a recipe's log folder: the reward-hacking monitor's page
            path = build_rl_report(args.run, args.out)
            print(f"wrote {path} ({time.perf_counter() - start:.1f} s); open it in a browser, no server needed")
            return 0
    path = build_report(args.run, args.out)
    size = sum(f.stat().st_size for f in [path, *page_assets(path).glob("*"),
                                          *run.frames.glob("*.jpg")] if f.is_file())
    print(f"wrote {path} ({size / 1e6:.1f} MB with its images, {time.perf_counter() - start:.1f} s); open it in a "
          "browser, no server needed")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import json

    from torchrl_d2r.optim import read_best_instruction
    from torchrl_d2r.optim.workflows import evaluate_on_demos

    if args.run is not None:
        _reuse_run_data(args)
    if args.reward_model:
        return _evaluate_reward_models(args)
    if (args.instruction is None) == (args.run is None):
        raise ValueError("give exactly one of --instruction TEXT or --run RUN_DIR (got both or neither).")
    if args.report and args.run is None:
        raise ValueError("--report needs --run RUN (the page is a run's).")
    sel, _ = _load_d_sub(args)
    instruction = read_best_instruction(args.run) if args.run is not None else args.instruction
    instruction = _instruction(instruction, sel.task, args, dataset_task=sel.dataset_task)
    critic = _critic(args)
    _random_weights_notice(critic.backend)

    def printed(split, ev):
        _print_confusion(f"{split:<8}", ev.confusion.as_dict())
        print(f"{'':<10}malformed answers ({ev.rule.mode} rule): {ev.n_malformed} of {len(ev.clips)}; "
              f"ROC AUC of P(1) {ev.auc:.3f}")

    try:
        done = evaluate_on_demos(critic, sel.d_sub, instruction, run=args.run, lam=args.lam, progress=True,
                                 on_split=printed, threshold="auto" if args.threshold == "auto" else None,
                                 chunk=_clip_chunk(critic.backend))
    except BaseException:  # a split that could not be scored: what the backend saw is the first thing to look at
        _print_backend(critic.backend)
        raise
    if done.result.threshold is not None:
        _print_auto_threshold(done.result, done.record["optimize"]["objective"])
    _print_backend(done.record["backend"])  # the counts of this instruction's scoring, as recorded
    if args.run is not None:
        _finish_report(args.run, write=args.report)
    if args.json:
        Path(args.json).write_text(json.dumps(done.record, indent=2))
        print(f"wrote {args.json}")
    return 0


def _print_auto_threshold(result, objective_at_half: float) -> None:
    """``--threshold auto``: the threshold chosen on the optimization split, then every split decided with it."""
    choice = result.threshold
    print(f"threshold auto: P(1) > {choice.tau:.4f}, chosen on the optimization split by TNR + {result.lam:g}·TPR "
          f"(objective {choice.objective:.4f}; at 0.5: {objective_at_half:.4f})")
    for split, ev in result.at_threshold().items():
        _print_confusion(f"{split:<8} at {choice.tau:.3f}", ev.confusion.as_dict())


def _evaluate_reward_models(args: argparse.Namespace) -> int:
    """``d2r evaluate --reward-model A --reward-model B ...``: every model on the same D_sub, one table."""
    import json

    from torchrl_d2r.optim import read_best_instruction
    from torchrl_d2r.optim.reward_model_report import compare_reward_models, format_reward_model_table

    sel, _ = _load_d_sub(args)
    d_sub, task = sel.d_sub, sel.task
    instruction = args.instruction
    if args.run is not None:
        instruction = read_best_instruction(args.run)
    instruction = _instruction(instruction or "generic", task, args, dataset_task=sel.dataset_task)
    critic = _critic(args)  # the backend (and its thread/prefix settings)
    _random_weights_notice(critic.backend)
    s3d = (args.s3d_weights, args.s3d_dict) if args.s3d_weights else None
    rows = compare_reward_models(args.reward_model, critic.backend, d_sub, instruction=instruction, task=task,
                                 answer_rule=critic.answer_rule, real_robot=args.real_robot, seed=args.seed,
                                 lam=args.lam, stride=args.clip_stride, s3d_files=s3d)
    print(format_reward_model_table(rows))
    print(f"malformed answers count by the {args.answer_rule} rule (--answer-rule)")
    backend = _print_backend(critic.backend)
    if args.json:
        Path(args.json).write_text(json.dumps({"instruction": instruction, "task": task, "backend": backend,
                                               "reports": [r.as_dict() for r in rows]}, indent=2))
        print(f"wrote {args.json}")
    return 0


def _add_dsub_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--demos", required=True, help="LeRobot demo dataset (folder or hub repo id)")
    p.add_argument("--critic", required=True, help="critic model (hub id or folder) or server URL (http://.../v1)")
    p.add_argument("--camera", default=None,
                   help="image feature the critic reads, full name (observation.images.front) or short (front); "
                        "default: from d2r.json, or the dataset's only image feature")
    p.add_argument("--episodes", default=None, metavar="LIST",
                   help="episode indices to use, in order (e.g. 0-9 or 0,2,5): the first --num-demos optimize, "
                        "the next --num-test are held out (default: all, in dataset order, from --first-demo)")
    p.add_argument("--first-demo", type=_NON_NEGATIVE, default=None, metavar="N",
                   help="episode index of the first optimization demo: the episodes used are N, N+1, ... "
                        "(default 0; the official code starts its real-robot set at 3; not with --episodes, "
                        "which names the episodes itself)")
    p.add_argument("--num-demos", type=_POSITIVE, default=None,
                   help="optimization demos (default 3, or every episode of a smaller dataset)")
    p.add_argument("--num-test", type=_NON_NEGATIVE, default=None,
                   help="held-out demos after them (default: the task's; 5 for datasets made elsewhere; fewer if "
                        "the dataset has fewer)")
    p.add_argument("--task-description", default=None, metavar="TEXT",
                   help="the task in words, for the generic instruction (default: d2r.json, else the dataset's task)")
    labels = p.add_mutually_exclusive_group()
    labels.add_argument("--success-key", default="next.success", metavar="FEATURE",
                        help="per-frame success label feature, next.* meaning (default next.success)")
    labels.add_argument("--success-last-k", type=_POSITIVE, default=None, metavar="K",
                        help="datasets without labels: every episode is a successful demo whose last K frames "
                             "show success")
    labels.add_argument("--success-reward-above", type=_number(), default=None, metavar="X",
                        help="datasets without labels: success where next.reward > X")
    p.add_argument("--frame-size", type=_POSITIVE, default=224,
                   help="decoded frames of any resolution are resized to this square size, as the critic does "
                        "(default 224, the paper's)")
    p.add_argument("--frame-stride", type=_POSITIVE, default=1, metavar="N",
                   help="keep every N-th recorded frame (high-fps recordings: fewer clips, a shorter reference demo "
                        "for the meta-critic; labels stay aligned). Default 1")
    p.add_argument("--answer-rule", choices=["official", "renormalize"], default="official",
                   help="a critic answer that is not exactly 0/1: 'official' (default) counts it as an error (a "
                        "false positive on a negative clip, a false negative on a positive one; no success in RL); "
                        "'renormalize' decides from P(1) over the two answer tokens anyway")
    p.add_argument("--min-answer-mass", type=_number(0.0, 1.0), default=0.0,
                   help="also malformed when P(0) + P(1) is below this (e.g. 0.5; for logit-only backends; "
                        "default 0 = off)")
    p.add_argument("--raw-labels", action="store_true", help="turn off 'success once is enough'")
    p.add_argument("--label-alignment", choices=["frame", "official"], default="frame",
                   help="frame (default): a frame is labelled with the success of the state it shows (row t-1's "
                        "next.success); official: row t's next.success, the official code's pairing (exact "
                        "reproduction; labels the frame before a success a success)")
    p.add_argument("--threshold", type=_threshold, default=0.5,
                   help="decision threshold on P(1) (0.5: P(1) > P(0)); evaluate also takes 'auto': the threshold "
                        "that maximizes the objective on the optimization split, applied to every split")
    p.add_argument("--lam", type=_number(0.0), default=0.01, help="λ of TNR + λ·TPR")
    p.add_argument("--real-robot", action="store_true",
                   help="real-robot demos: 'a robot', not 'a simulated robot', in the critic's and meta-critic's "
                        "prompts, 'this robot' in the generic instruction (the paper's wording; docs/real-robot.md)")
    p.add_argument("--threads", type=_POSITIVE, default=1, help="torch threads for in-process models")
    p.add_argument("--no-shared-prefix", action="store_true",
                   help="score every prompt in full (in-process critic; default: shared image prefix)")
    p.add_argument("--prefix-cache", type=_cache_size, default="auto",
                   help="clip prefixes (KV caches) the in-process critic keeps across instructions (default auto: "
                        "every D_sub clip, within --cache-memory; ~56 MB each for an 8B model in bf16)")
    p.add_argument("--vision-cache", type=_cache_size, default="auto",
                   help="frames whose vision-encoder outputs the in-process critic keeps (default auto: every "
                        "distinct D_sub frame, within --cache-memory)")
    p.add_argument("--cache-memory", type=_number(0.0), default=None, metavar="GIB",
                   help="GiB the auto-sized caches may take together, frames first (default 20: a 300-clip D_sub "
                        "of an 8B model in bf16 needs ~16)")
    g = p.add_argument_group("server backends (--critic/--meta given as http(s)://.../v1 URLs)")
    g.add_argument("--timeout", type=_number(0.0, low_open=True), default=None, metavar="SECONDS",
                   help="seconds one try of a request may wait for the server (default 20, or $D2R_TIMEOUT); "
                        "with the retries a clip gets about a minute")
    g.add_argument("--generate-timeout", type=_number(0.0, low_open=True), default=None, metavar="SECONDS",
                   help="seconds one try of a meta-critic reply may take (default 300, or $D2R_GENERATE_TIMEOUT)")
    g.add_argument("--retries", type=_NON_NEGATIVE, default=None,
                   help="retries of a failed or timed-out request (default 2, or $D2R_RETRIES)")
    g.add_argument("--concurrency", type=_POSITIVE, default=None,
                   help="requests in flight at once (default 8, or $D2R_CONCURRENCY)")
    g.add_argument("--deadline", type=_number(0.0), default=None, metavar="SECONDS",
                   help="seconds all requests together may take; 0 = none (default none, or $D2R_DEADLINE)")
    g.add_argument("--label-logprobs", choices=("auto", "ids", "top"), default="auto",
                   help="how the critic's P(\"1\") is read: the label tokens' own log-probs where the server gives "
                        "them (vLLM; auto, the default), required (ids), or the top 20 alternatives (top)")
    g.add_argument("--constrain-answer", action="store_true",
                   help="allow only \"0\"/\"1\" as the critic's answer (vLLM's allowed_token_ids): no served answer "
                        "is malformed; P(\"1\") is unchanged (docs/vllm.md)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``d2r`` (one subcommand per pipeline step)."""
    parser = argparse.ArgumentParser(
        prog="d2r",
        description="Demo2Reward: turn a frozen VLM into a reliable reward for robot RL (TorchRL-native).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("collect", help="record scripted MetaWorld demos as a LeRobot v3 dataset")
    p.add_argument("--task", required=True, help="e.g. metaworld/box-close")
    p.add_argument("--episodes", type=_POSITIVE, default=3, help="demos to record (default 3)")
    p.add_argument("--out", required=True, help="new dataset folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--seed", type=_NON_NEGATIVE, default=0)
    p.add_argument("--max-steps", type=_POSITIVE, default=None, help="episode length (default: the task's)")
    p.add_argument("--policy-pixels", action="store_true", help="also record the policy view")
    p.add_argument("--policy-size", type=_int_at_least(8), default=84)
    p.add_argument("--critic-size", type=_int_at_least(8), default=224)
    p.add_argument("--keep-failures", action="store_true", help="write episodes that do not end in success too")
    p.add_argument("--max-attempts", type=_POSITIVE, default=None, help="give up after this many episodes")
    p.add_argument("--no-shadows", action="store_true", help="render without shadows (faster, looks different)")
    p.add_argument("--render", choices=("successes", "always"), default="successes",
                   help="successes (default): roll attempts out without cameras and render only the successful "
                        "ones, replayed from the same reset (same frames); always: render every attempt")
    p.set_defaults(func=_cmd_collect)

    p = sub.add_parser("convert-robomimic", help="replay a RoboMimic HDF5 file into a LeRobot v3 dataset")
    p.add_argument("file", help="RoboMimic HDF5 file (e.g. can/ph/low_dim_v15.hdf5)")
    p.add_argument("--out", required=True, help="new dataset folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--critic-camera", default="agentview")
    p.add_argument("--critic-size", type=_int_at_least(8), default=224)
    p.add_argument("--policy-camera", default=None, help="also record this camera as the policy view")
    p.add_argument("--policy-size", type=_int_at_least(8), default=84)
    p.add_argument("--max-demos", type=_POSITIVE, default=None)
    p.add_argument("--no-shadows", action="store_true")
    p.set_defaults(func=_cmd_convert_robomimic)

    p = sub.add_parser("optimize", help="optimize the critic's instruction on demos (Demo2Reward)")
    _add_dsub_args(p)
    p.add_argument("--meta", action="append", required=True,
                   help="meta-critic model or URL (repeatable); preset-edits: the no-LLM ablation (random edits "
                        "with the paper's prompts' sentences)")
    p.add_argument("--steps", type=_POSITIVE, default=100,
                   help="refinement steps per run (default 100)")
    p.add_argument("--restarts", type=_POSITIVE, default=5,
                   help="runs per meta-critic, each its own seed (default 5)")
    p.add_argument("--seed", type=_NON_NEGATIVE, default=0)
    p.add_argument("--select-by", choices=["optimize", "test"], default="optimize")
    p.add_argument("--reference", choices=["first", "random"], default="first",
                   help="reference demo shown to the meta-critic (official code: the first)")
    p.add_argument("--max-new-tokens", type=_POSITIVE, default=1000, help="meta-critic token budget")
    p.add_argument("--initial-instruction", default=None,
                   help="default: the paper's generic instruction; preset:NAME starts from a paper's result "
                        "(`d2r presets`)")
    p.add_argument("--out", required=True, help="run directory (an existing one is resumed)")
    p.add_argument("--no-racing", action="store_true",
                   help="score every candidate on every clip (default: stop once it cannot beat the incumbent)")
    p.add_argument("--no-score-cache", action="store_true", help="do not keep scores in RUN/score_cache.sqlite")
    p.add_argument("--parallel-runs", type=_POSITIVE, default=1, metavar="N",
                   help="(meta model, restart) runs at once, sharing the backends (default 1); the same logs and "
                        "result as one after another. Needs server backends (URLs): all runs' requests share "
                        "--concurrency, so size that to the server's batch (docs/optimizer.md, 'Parallel runs')")
    p.add_argument("--report", action="store_true", help="also write RUN/report.html (`d2r report RUN`)")
    p.set_defaults(func=_cmd_optimize)

    from torchrl_d2r.critics.registry import reward_model_names

    p = sub.add_parser("evaluate", help="confusion matrix of an instruction (or of reward models) on D_sub")
    _add_dsub_args(p)
    p.add_argument("--instruction", default=None,
                   help="instruction text, 'generic' (the paper's initial one) or preset:NAME (`d2r presets`)")
    p.add_argument("--run", default=None,
                   help="an optimize run directory: its best.json's instruction, on the run's own split and settings "
                        "(RUN/data.json; a D_sub/decision flag given with another value is an error)")
    p.add_argument("--json", default=None, help="write the report here")
    p.add_argument("--reward-model", action="append", default=[], metavar="NAME", choices=reward_model_names(),
                   help="evaluate reward models instead (repeatable; one table): " + ", ".join(reward_model_names()))
    p.add_argument("--seed", type=_NON_NEGATIVE, default=0,
                   help="which demo is in context (icl, gvl) and GVL's shuffles")
    p.add_argument("--clip-stride", type=_POSITIVE, default=1, help="reward models: every K-th clip only (quick look)")
    p.add_argument("--s3d-weights", default=None, help="roboclip: s3d_howto100m.pth (local path)")
    p.add_argument("--s3d-dict", default=None, help="roboclip: s3d_dict.npy (local path)")
    p.add_argument("--report", action="store_true", help="with --run: also write RUN/report.html")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("report", help="one static HTML page of an optimize run (curves, diffs, the clips it gets "
                                      "wrong) or of an RL run (what its reward paid that GT did not)")
    p.add_argument("run", help="a `d2r optimize --out` run directory, or a recipe run's folder")
    p.add_argument("--out", default=None, help="the page (default RUN/report.html; its images beside it)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("presets", help="the paper's instructions (generic and discovered), usable as preset:NAME")
    p.add_argument("name", nargs="?", default=None, help="print this preset's full text")
    p.set_defaults(func=_cmd_presets)

    p = sub.add_parser("tiny-vlm", help="build a tiny random-weight Qwen3-VL (for smoke runs and tests)")
    p.add_argument("--out", required=True, help="model folder")
    p.add_argument("--seed", type=_NON_NEGATIVE, default=0)
    p.add_argument("--in-format", action="store_true",
                   help='its greedy answer to the critic prompt is always "0" or "1", P("1") moving with the clip '
                        "and the instruction (the rest of the weights random)")
    p.add_argument("--calibrate-on", metavar="DEMOS", default=None,
                   help="with --in-format: centre P(\"1\") of the task's initial instruction on these demos' clips")
    p.add_argument("--head-dim", type=int, choices=(16, 32, 64), default=16,
                   help="attention head size (vLLM's CPU attention needs 32 or more)")
    p.set_defaults(func=_cmd_tiny_vlm)

    p = sub.add_parser("serve", help="serve a transformers VLM over an OpenAI-compatible API (tests, smoke runs)")
    p.add_argument("--model", required=True, help="hub id or folder")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=_port, default=8000, help="0 picks a free port (printed)")
    p.add_argument("--device", default="auto")
    p.add_argument("--served-model-name", default=None)
    p.add_argument("--threads", type=_POSITIVE, default=1, help="torch threads")
    p.set_defaults(func=_cmd_serve)
    for p in sub.choices.values():  # what the library's messages call a parameter, each command calls a flag
        p.set_defaults(parameter_flags=_parameter_flags(p))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``d2r`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except (ValueError, FileExistsError, FileNotFoundError, RuntimeError) as err:
        _report_error(args.command, err, args.parameter_flags)
        return 2


def _report_error(command: str, err: BaseException, flags: dict[str, tuple[str, bool]] | None = None) -> None:
    """An error as one line on stderr, with the messages of the errors it was raised from (which the line would
    otherwise drop), its parameters named as the command's ``flags`` (:func:`_as_flags`). The errors this library
    raises are written to be read, so they come alone; one raised inside another library (a torch
    ``RuntimeError``, say) or with ``D2R_TRACEBACK=1`` set also gets its traceback."""
    import os
    import traceback

    frames = traceback.extract_tb(err.__traceback__)
    ours = bool(frames) and Path(frames[-1].filename).resolve().is_relative_to(Path(__file__).resolve().parent)
    if not ours or os.environ.get("D2R_TRACEBACK", "") not in ("", "0"):
        traceback.print_exception(err, file=sys.stderr)
    print(f"d2r {command}: error: {_as_flags(_error_text(err), flags or {})}", file=sys.stderr)


def _error_text(err: BaseException) -> str:
    """``err``'s message (its type where it has none), then each error it was raised from, unless the message above
    already quotes it."""
    text = str(err) or type(err).__name__
    seen, cause = {id(err)}, err.__cause__ or (None if err.__suppress_context__ else err.__context__)
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        message = str(cause)
        if not message or message not in text:
            text += f"\n  caused by {type(cause).__name__}" + (f": {message}" if message else "")
        cause = cause.__cause__ or (None if cause.__suppress_context__ else cause.__context__)
    return text


if __name__ == "__main__":
    sys.exit(main())
