"""The Demo2Reward instruction optimizer: meta-critic proposals accepted when TNR + λ·TPR improves."""
from __future__ import annotations

import copy
import threading
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_EXCEPTION, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.critics.best_json import BEST_JSON, read_best_instruction
from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClipDataset
from torchrl_d2r.optim.evaluate import Evaluation, evaluate_instruction, fit_critic_caches
from torchrl_d2r.optim.prompts import build_meta_query, parse_meta_answer
from torchrl_d2r.optim.race import RACE_SCHEDULES, RaceHistory, RaceRejection, race_instruction
from torchrl_d2r.optim.run_lock import RunDirectoryLock
from torchrl_d2r.run_files import RunFiles, json_line, read_json, read_jsonl, write_json
from torchrl_d2r.vlm.base import AnswerRule, SamplingParams, VLMBackend, backend_counters
from torchrl_d2r.vlm.score_cache import CachedVLM

#: How a race orders a candidate's clips (``Demo2RewardOptimizer(race_order=...)``).
RACE_ORDERS = ("history", "incumbent")

__all__ = ["OptimizerSettings", "RunResult", "OptimizationResult", "Demo2RewardOptimizer", "BEST_JSON",
           "read_best_instruction"]

@dataclass
class OptimizerSettings:
    """Hyperparameters of Demo2Reward (defaults: the paper's and the official code's).

    Args:
        steps: refinement steps per run (I = 100).
        restarts: runs per meta-critic model, each with its own seed (K = 5).
        lam: λ of the objective TNR + λ·TPR.
        num_failures: failure cases shown to the meta-critic per step.
        nth_frame: the reference demo is shown every ``nth_frame``-th frame from a random offset in
            ``[0, nth_frame]``.
        reference: ``"first"`` (the official code: always the first optimization demo) or ``"random"``
            (a random optimization demo each step, as the paper's text describes).
        test_every: score the incumbent on the held-out test split every this many steps (and at the end).
        select_by: pick the final prompt by its ``"optimize"`` objective (the paper) or its held-out
            ``"test"`` objective (guards against overfitting to few demos; needs a test split).
        sampling: the meta-critic's sampling ("explore": temperature 1.3, top-p 0.97, top-k 50, 1000 tokens).
        seed: base seed; run ``r`` of meta-critic ``m`` uses ``(seed, m, r)``.
        real_robot: drop "simulated" from the prompts.
    """

    steps: int = 100
    restarts: int = 5
    lam: float = 0.01
    num_failures: int = 5
    nth_frame: int = 3
    reference: Literal["first", "random"] = "first"
    test_every: int = 20
    select_by: Literal["optimize", "test"] = "optimize"
    sampling: SamplingParams = field(
        default_factory=lambda: SamplingParams(max_new_tokens=1000, temperature=1.3, top_p=0.97, top_k=50)
    )
    seed: int = 0
    real_robot: bool = False

    def __post_init__(self) -> None:
        # a bad value must fail here, not as an empty loop that "succeeds" or a max() of no runs
        for name, low in (("steps", 1), ("restarts", 1), ("num_failures", 0), ("nth_frame", 1), ("test_every", 1),
                          ("seed", 0)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"OptimizerSettings: {name} must be an integer >= {low}, got {value!r}.")
        if not self.lam >= 0:
            raise ValueError(f"OptimizerSettings: lam must be >= 0, got {self.lam!r}.")
        if self.reference not in ("first", "random"):
            raise ValueError(f"OptimizerSettings: reference must be 'first' or 'random', got {self.reference!r}.")
        if self.select_by not in ("optimize", "test"):
            raise ValueError(f"OptimizerSettings: select_by must be 'optimize' or 'test', got {self.select_by!r}.")

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class RunResult:
    """One run (one meta-critic model, one restart).

    Args:
        run: its name.
        meta_model: the meta-critic's name.
        restart: the restart index.
        instruction: its best instruction.
        objective: that instruction's objective on the optimization set.
        confusion: its confusion matrix there.
        test_objective: on the held-out split (``None`` without one).
        test_confusion: its confusion matrix there.
        accepted_steps: the steps whose candidate was accepted.
        parse_failures: meta-critic replies without "Final Instruction:".
        degenerate: the best instruction never says 1 (TPR = 0).
        steps: the run's steps.
        empty_proposals: replies that gave an empty instruction (skipped, not scored).
        malformed: malformed critic answers of the best instruction on the optimization set.
        malformed_answers: malformed critic answers over every candidate scored in the run (raced ones as far
            as they were scored).
    """

    run: str
    meta_model: str
    restart: int
    instruction: str
    objective: float
    confusion: dict
    test_objective: float | None
    test_confusion: dict | None
    accepted_steps: list[int]
    parse_failures: int
    degenerate: bool
    steps: int = 0
    empty_proposals: int = 0
    malformed: int = 0
    malformed_answers: int = 0


@dataclass
class OptimizationResult:
    """The best instruction over all runs, and every run.

    Args:
        instruction: the best instruction.
        best_run: the run it came from.
        objective: its objective on the optimization set.
        confusion: its confusion matrix there.
        test_objective: on the held-out split (``None`` without one).
        test_confusion: its confusion matrix there.
        initial: the initial instruction's numbers.
        runs: every run.
        degenerate: the best instruction never says 1 (TPR = 0).
        answer_rule: the critic's answer rule (:class:`~torchrl_d2r.vlm.base.AnswerRule` as a dict).
        malformed: malformed critic answers of the best instruction (``{"optimize": n, "test": n}``).
        backend: the critic backend's counters over the whole optimization (malformed answers, retries,
            unscored queries, cache hits; :func:`~torchrl_d2r.vlm.base.backend_counters`).
    """

    instruction: str
    best_run: str
    objective: float
    confusion: dict
    test_objective: float | None
    test_confusion: dict | None
    initial: dict
    runs: list[RunResult]
    degenerate: bool
    answer_rule: dict = field(default_factory=lambda: AnswerRule().as_dict())
    malformed: dict = field(default_factory=dict)
    backend: dict = field(default_factory=dict)

    @property
    def proposal_counts(self) -> dict[str, int]:
        """Over every run: the meta-critic's ``proposals`` (one per step), how many ``parsed`` (had a
        "Final Instruction:" line) and how many were ``accepted`` (improved their run's objective)."""
        proposals = sum(r.steps for r in self.runs)
        return {"proposals": proposals, "parsed": proposals - sum(r.parse_failures for r in self.runs),
                "accepted": sum(len(r.accepted_steps) for r in self.runs)}

    @property
    def all_proposals_unparsed(self) -> bool:
        """Every meta-critic reply of every run failed to parse (a meta-critic ignoring the format, or a token
        budget too small for "Final Instruction:")."""
        counts = self.proposal_counts
        return counts["proposals"] > 0 and counts["parsed"] == 0


@dataclass
class _RunView:
    """What one run has scored itself. A run's log (which candidates it races, the clips each step scored) is
    computed from this view, never from what other runs happened to score before it, so the runs give the same
    logs one after another, in any order, or all at once. (The scores themselves are shared: an evaluation
    another run made is reused, and with the score cache a race of a candidate another run scored reads its
    clips from the file.)"""

    seen: set = field(default_factory=set)  # (instruction, split) this run has scored on every clip
    clips: int = 0  # clips this run's evaluations and races needed
    # which clips this run's candidates got wrong: the order its races score clips in (rebuilt from the log on
    # resume, so a resumed run races as the uninterrupted one)
    history: RaceHistory = field(default_factory=RaceHistory)


@dataclass
class _RunState:
    """One run's incumbent and counters as its steps go (replayed from the log on resume)."""

    best: Evaluation
    accepted: list[int] = field(default_factory=list)  # the steps whose proposal was accepted
    parse_failures: int = 0
    empty: int = 0  # empty proposals skipped
    malformed: int = 0  # malformed critic answers of the proposals' scoring
    tested: str | None = None  # the last instruction scored on the test split


class _RunStopped(Exception):
    """Another parallel run failed: this one stops at its next step (its log stays resumable)."""


class Demo2RewardOptimizer:
    """Optimizes the critic's instruction on demonstrations (Demo2Reward, Method §3.3).

    Each step the meta-critic sees the current best instruction, a reference demonstration (frames with
    their labels), the confusion summary on the optimization set and up to 5 clips the critic got wrong,
    and proposes a rewrite; it is kept only if it strictly improves TNR + λ·TPR. Malformed critic answers follow
    the critic's ``answer_rule`` (``official``: an error for both classes, in the objective and in racing, and
    shown raw in the failure cases). An empty proposal is skipped (not scored) and counted. Runs are repeated with
    several seeds and meta-critic models and the best instruction over all is the result. Every step is
    appended to ``run_dir/runs/<run>/steps.jsonl``; a killed run resumes from its directory to the same
    result (per-step random streams are derived from the seed, the run and the step).

    Args:
        critic: the critic whose instruction is optimized.
        meta_critics: one or more meta-critic backends.
        d_sub: the prefix clips (optimization split, and optionally a test split).
        initial_instruction: ℓ, e.g. ``generic_instruction(task)``.
        run_dir: where logs and ``best.json`` go.

    Keyword Args:
        settings: :class:`OptimizerSettings`.
        progress: progress bar.
        racing: score a candidate only until it can no longer beat the incumbent
            (:func:`~torchrl_d2r.optim.race.race_instruction`); accepted prompts, the final prompt and the
            incumbent's statistics are those of full evaluation. Rejected candidates are logged with their
            bound and how many clips were scored.
        race_chunk: the most clips scored between two bound checks.
        race_schedule: when a race checks its bound. ``"doubling"`` (default): after ``race_first`` clips, then
            doubling up to ``race_chunk`` (:func:`~torchrl_d2r.optim.race.race_checkpoints`: 1, 2, 4, 8, 16, 32,
            48, …); ``"needed"``: after as many clips as the candidate must get wrong before it could be stopped
            (at most ``race_chunk``), so it stops after exactly the clips a check after every clip would
            (:func:`~torchrl_d2r.optim.race.clips_needed`) — 3 % fewer clips over 5 × 100 box-close steps, but 3×
            the critic calls (docs/performance.md). Accepted prompts do not depend on it.
        race_first: ``"doubling"`` only: clips scored before a race's first bound check
            (``race_first=race_chunk`` checks every ``race_chunk`` clips).
        race_order: the order a race scores clips in. ``"history"`` (default): the clips this run's earlier
            candidates got wrong first, weighted by what an error there takes off the bound
            (:func:`~torchrl_d2r.optim.race.race_order`); ``"incumbent"``: negatives first, those the
            incumbent found most success-like first, then positives (the order before 2026-12-22). Accepted
            prompts do not depend on it; the clips a rejected candidate costs do.
        score_cache: keep every (model, clip, instruction) score in ``run_dir/score_cache.sqlite``
            (:class:`~torchrl_d2r.vlm.CachedVLM`), so a resumed run, a repeated candidate or ``d2r evaluate
            --run`` scores nothing twice.
        parallel_runs: how many (meta model, restart) runs go at once, in threads sharing the critic and
            meta-critic backends. The result, every run's ``steps.jsonl`` (all but each step's wall time,
            ``seconds``) and ``best.json`` are those of the runs one after another, and a parallel run resumes
            like a sequential one (with any ``parallel_runs``). It pays off with server backends
            (:class:`~torchrl_d2r.vlm.OpenAIVLM`): all runs' requests are in flight together, at most the
            client's ``concurrency``, so a batching server (vLLM) fills its batch. In-process backends
            (:class:`~torchrl_d2r.vlm.TransformersVLM`) run one forward at a time and are refused with
            ``parallel_runs > 1``: serve the model instead (``d2r serve`` or vLLM). Identical results need a
            deterministic critic: a server whose scores depend on what else is in its batch (floating-point
            batch effects) can change a decision near the threshold in any run, sequential or parallel.

    The critic backend's ``"auto"`` caches (the in-process default) are sized for D_sub here
    (:func:`~torchrl_d2r.optim.evaluate.fit_critic_caches`; ``cache_sizes`` keeps what was chosen).

    Examples:
        >>> opt = Demo2RewardOptimizer(critic, [meta], d_sub, generic_instruction("close the box"),  # doctest: +SKIP
        ...                            "runs/box", parallel_runs=5)
        >>> opt.run().instruction  # doctest: +SKIP
    """

    def __init__(
        self,
        critic: VLMSuccessDetector,
        meta_critics: Sequence[VLMBackend],
        d_sub: PrefixClipDataset,
        initial_instruction: str,
        run_dir: str | Path,
        *,
        settings: OptimizerSettings | None = None,
        progress: bool = True,
        racing: bool = True,
        race_chunk: int = 16,
        race_first: int = 1,
        race_order: str = "history",
        race_schedule: str = "doubling",
        score_cache: bool = True,
        parallel_runs: int = 1,
    ) -> None:
        if not meta_critics:
            raise ValueError("Demo2RewardOptimizer: give at least one meta-critic backend.")
        if not isinstance(parallel_runs, (int, np.integer)) or parallel_runs < 1:
            raise ValueError(f"Demo2RewardOptimizer: parallel_runs must be an integer >= 1, got {parallel_runs!r}.")
        if parallel_runs > 1:
            for role, backend in (("critic", critic.backend), *(("meta-critic", m) for m in meta_critics)):
                if not getattr(backend, "concurrent_calls", False):
                    raise ValueError(
                        f"Demo2RewardOptimizer: parallel_runs={parallel_runs} needs backends that serve several "
                        f"callers at once, but the {role} {backend.name!r} ({type(backend).__name__}) is an "
                        "in-process model: it runs one forward at a time, so parallel runs would only queue for it "
                        "(and its prefix and vision caches are not thread-safe). Serve the model and pass its URL "
                        "(`d2r serve --model MODEL`, or vLLM: docs/optimizer.md, \"Parallel runs\"), or use "
                        "parallel_runs=1."
                    )
        self.parallel_runs = int(parallel_runs)
        self.run_dir = Path(run_dir)
        self.files = RunFiles(run_dir)
        if score_cache:
            critic = copy.copy(critic)  # the caller's critic keeps its own backend
            critic.backend = CachedVLM(critic.backend, self.files.score_cache)
        self.critic = critic
        self.racing = racing
        self.race_chunk = race_chunk
        self.race_first = race_first
        if race_order not in RACE_ORDERS:
            raise ValueError(f"Demo2RewardOptimizer: race_order={race_order!r}; use one of {RACE_ORDERS}.")
        self.race_order = race_order
        if race_schedule not in RACE_SCHEDULES:
            raise ValueError(f"Demo2RewardOptimizer: race_schedule={race_schedule!r}; use one of {RACE_SCHEDULES}.")
        self.race_schedule = race_schedule
        self.meta_critics = list(meta_critics)
        self.d_sub = d_sub
        self.initial_instruction = initial_instruction
        self.settings = settings or OptimizerSettings()
        self.progress = progress
        self.has_test = bool(d_sub.split("test"))
        if self.settings.select_by == "test" and not self.has_test:
            raise ValueError("Demo2RewardOptimizer: select_by='test' needs a held-out test split (num_test > 0).")
        self.answer_rule = AnswerRule.of(getattr(critic, "answer_rule", None))
        self._cache: dict[tuple[str, str], Evaluation] = {}
        self._pending: dict[tuple[str, str], Future] = {}  # evaluations some run is computing now
        self._lock = threading.Lock()
        # clips this optimizer sent to the critic (optimization and test splits, after its in-memory cache), for
        # cost accounting; with parallel runs it depends on which run got to a shared evaluation first
        self.clips_scored = 0
        self._best_so_far = -np.inf
        self.cache_sizes = fit_critic_caches(self.critic, d_sub)
        if self.cache_sizes is not None and progress:
            tqdm.write(f"critic caches: {self.cache_sizes}")

    # ---- evaluation ---------------------------------------------------------------------------
    def evaluate(self, instruction: str, split: str = "optimize", *, view: _RunView | None = None) -> Evaluation:
        """The instruction's evaluation (each (instruction, split) is scored once per optimizer, also when several
        runs ask for it at once). ``view``: the run asking, which counts the clips as its own cost the first time."""
        key = (instruction, split)
        with self._lock:
            ev = self._cache.get(key)
            pending = self._pending.get(key) if ev is None else None
            owner = ev is None and pending is None
            if owner:
                pending = self._pending[key] = Future()
        if ev is None and not owner:
            ev = pending.result()  # another run is scoring it: wait for that evaluation
        elif owner:
            try:
                # a full evaluation is hundreds of clips: its own bar (counting clips) shows that scoring moves
                # (not with parallel runs: several bars from several threads would garble the output)
                ev = evaluate_instruction(self.critic, self.d_sub, instruction, split,  # type: ignore[arg-type]
                                          progress=self.progress and self.parallel_runs == 1)
            except BaseException as err:
                with self._lock:
                    self._pending.pop(key)
                pending.set_exception(err)
                raise
            with self._lock:
                self._cache[key] = ev
                self._pending.pop(key)
                self.clips_scored += len(ev.clips)
            pending.set_result(ev)
        if view is not None and key not in view.seen:
            view.seen.add(key)
            view.clips += len(ev.clips)
        return ev

    def challenge(self, instruction: str, incumbent: Evaluation, *, view: _RunView | None = None
                  ) -> Evaluation | RaceRejection:
        """The candidate's full evaluation, or (racing) its rejection as soon as it cannot win. ``view``: the run
        asking; a candidate it has not fully scored itself is raced (whatever other runs scored)."""
        key = (instruction, incumbent.split)
        with self._lock:
            known = key in view.seen if view is not None else key in self._cache
        history = view.history if view is not None and self.race_order == "history" else None
        if not self.racing or known:
            ev = self.evaluate(instruction, incumbent.split, view=view)
            if history is not None:
                history.record_evaluation(ev)
            return ev
        out = race_instruction(self.critic, self.d_sub, instruction, incumbent, lam=self.settings.lam,
                               chunk=self.race_chunk, first=self.race_first, history=history,
                               schedule=self.race_schedule)
        n = out.clips_scored if isinstance(out, RaceRejection) else len(out.clips)
        with self._lock:
            self.clips_scored += n
            if isinstance(out, Evaluation):
                self._cache.setdefault(key, out)  # the same numbers as a full evaluation's
        if view is not None:
            view.clips += n
            if isinstance(out, Evaluation):
                view.seen.add(key)
        return out

    # ---- one step -----------------------------------------------------------------------------
    def _reference(self, rng: np.random.Generator):
        opt_demos = sorted({c.demo for c in self.d_sub.split("optimize")})
        demo = opt_demos[0] if self.settings.reference == "first" else int(rng.choice(opt_demos))
        episode = self.d_sub.demos[demo]
        labels = self.d_sub.frame_labels(demo)
        offset = int(rng.integers(0, self.settings.nth_frame + 1))
        frames = episode.images[self.d_sub.camera][offset::self.settings.nth_frame]
        return frames, labels[offset::self.settings.nth_frame], demo, offset

    def _propose(self, meta: VLMBackend, best: Evaluation, rng: np.random.Generator):
        fails = best.failure_indices()
        rng.shuffle(fails)
        failures = [best.failure_case(self.d_sub, i) for i in fails[: self.settings.num_failures]]
        frames, labels, demo, offset = self._reference(rng)
        query = build_meta_query(instruction=best.instruction, confusion=best.confusion, reference_frames=frames,
                                 reference_labels=labels, failures=failures, real_robot=self.settings.real_robot)
        sampling = SamplingParams(**{**asdict(self.settings.sampling), "seed": int(rng.integers(2**31 - 1))})
        # this reply's own token count (the backend's counter also moves with other runs' replies)
        (text,), tokens = meta.generate_counted([query], sampling)
        shown = [self._clip_id(best, i) for i in fails[:len(failures)]]
        return text, parse_meta_answer(text), {"reference_demo": demo, "offset": offset, "failures_shown": shown,
                                               "meta_tokens": tokens}

    @staticmethod
    def _clip_id(ev: Evaluation, i: int) -> list[int]:
        c = ev.clips[i]
        return [c.episode_index, c.t]

    # ---- runs ---------------------------------------------------------------------------------
    def _run_name(self, m: int, r: int) -> str:
        return f"meta{m}_restart{r}"

    def _load_log(self, path: Path) -> list[dict]:
        # the resuming writer: a line cut by a kill goes (run_files.read_jsonl), a damaged log is refused
        lines = read_jsonl(path, repair=True)
        steps = [x.get("step") if isinstance(x, dict) else None for x in lines]
        if steps != list(range(len(steps))):
            seen, dup = set(), []
            for k in steps:
                (dup.append(k) if k in seen else seen.add(k))
            missing = sorted(set(range(max((k for k in steps if isinstance(k, int)), default=-1) + 1)) - seen)
            raise ValueError(f"{path}: the step log is damaged (steps must be 0, 1, 2, ... once each; duplicated: "
                             f"{sorted(set(dup)) or 'none'}, missing: {missing or 'none'}), as when two processes "
                             "wrote the same run directory. Start a new run directory, or delete this run's "
                             "folder to run it again.")
        return lines

    def _test_entry(self, instruction: str, view: _RunView | None = None) -> dict:
        ev = self.evaluate(instruction, "test", view=view)
        return {"test_objective": ev.objective(self.settings.lam), "test_confusion": ev.confusion.as_dict(),
                "test_malformed": ev.n_malformed}

    def run_one(self, m: int, r: int, bar=None, *, stop: threading.Event | None = None) -> RunResult:
        """Runs (or resumes) restart ``r`` of meta-critic ``m``. ``stop``: set by another parallel run that failed;
        this one then stops before its next step."""
        s = self.settings
        name = self._run_name(m, r)
        log_path = self.files.steps(name)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        done = self._load_log(log_path)
        view = _RunView()
        state = _RunState(best=self.evaluate(self.initial_instruction, view=view))
        view.history.record_evaluation(state.best)
        self._replay(done, state, view)
        with log_path.open("a") as log:
            if not done:
                log.write(json_line(self._initial_entry(state, view)))
                log.flush()
            start = done[-1]["step"] + 1 if done else 1
            if done and start <= s.steps:
                tqdm.write(f"resuming {self.files.run_folder(name)} from step {start}")
            if bar is not None:
                bar.update(start - 1)
            for step in range(start, s.steps + 1):
                if stop is not None and stop.is_set():
                    raise _RunStopped(name)
                log.write(json_line(self._step(m, r, step, state, view)))
                log.flush()
                with self._lock:
                    self._best_so_far = best_so_far = max(self._best_so_far, state.best.objective(s.lam))
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(best=f"{best_so_far:.4f}", run=name)
        return self._run_result(m, r, state, view)

    def _replay(self, done: list[dict], state: _RunState, view: _RunView) -> None:
        """A resumed run's log replayed into ``state`` and ``view``: the incumbent is the last accepted candidate,
        and the view holds what the run had scored by then (the clips its next steps count depend on it)."""
        n_clips = len(state.best.clips)
        for entry in done:
            if entry.get("accepted"):
                state.best = self.evaluate(entry["candidate"], view=view)
                if entry["step"] > 0:  # step 0 is the initial instruction, not an accepted proposal
                    state.accepted.append(entry["step"])
            # every candidate with an objective (not raced out, not empty), and the incumbents scored on the test
            # split
            if entry.get("candidate") and entry.get("objective") is not None and "race" not in entry:
                view.seen.add((entry["candidate"], "optimize"))
            if "tested_instruction" in entry:
                view.seen.add((entry["tested_instruction"], "test"))
            if entry["step"] > 0 and "race" in entry and "scored_clips" in entry["race"]:
                view.history.record_logged("optimize", n_clips, entry["race"]["scored_clips"],
                                           entry["race"]["wrong_clips"])
            elif entry["step"] > 0 and "wrong_clips" in entry:
                view.history.record_logged("optimize", n_clips, range(n_clips), entry["wrong_clips"])
            state.parse_failures += int(not entry.get("parsed", True))
            state.empty += int(bool(entry.get("empty_proposal")))
            state.malformed += int(entry.get("malformed") or 0) if entry["step"] > 0 else 0
            state.tested = entry.get("tested_instruction", state.tested)

    def _initial_entry(self, state: _RunState, view: _RunView) -> dict:
        """Step 0 of a new run's log: the initial instruction, scored (and on the test split, when there is one)."""
        best = state.best
        entry = {"step": 0, "candidate": best.instruction, "accepted": True, "parsed": True,
                 "objective": best.objective(self.settings.lam), "confusion": best.confusion.as_dict(),
                 "malformed": best.n_malformed, "seconds": 0.0}
        if self.has_test:
            entry.update(self._test_entry(best.instruction, view), tested_instruction=best.instruction)
            state.tested = best.instruction
        return entry

    def _step(self, m: int, r: int, step: int, state: _RunState, view: _RunView) -> dict:
        """One step of a run: a proposal, its race or evaluation against the incumbent, the accept rule; the
        step's log entry. ``state`` takes an accepted candidate as the new incumbent."""
        s = self.settings
        t0 = time.perf_counter()
        rng = np.random.default_rng([s.seed, m, r, step])
        clips_before = view.clips
        text, answer, shown = self._propose(self.meta_critics[m], state.best, rng)
        tokens = shown.pop("meta_tokens")
        entry = {"step": step, "candidate": answer.instruction, "reasoning": answer.reasoning,
                 "parsed": answer.parsed, "raw_answer": text, **shown, "meta_tokens": tokens}
        state.parse_failures += int(not answer.parsed)
        if answer.instruction:
            cand = self.challenge(answer.instruction, state.best, view=view)
            if isinstance(cand, RaceRejection):
                entry.update(objective=None, confusion=None, accepted=False, race=cand.as_dict(),
                             malformed=cand.malformed_so_far)
            else:
                entry.update(objective=cand.objective(s.lam), confusion=cand.confusion.as_dict(),
                             accepted=cand.objective(s.lam) > state.best.objective(s.lam),
                             malformed=cand.n_malformed, wrong_clips=sorted(cand.failure_indices()))
            state.malformed += entry["malformed"]
            if entry["accepted"]:
                state.best = cand
                state.accepted.append(step)
        else:
            # The official code would score "" as an instruction; an empty prompt tells the critic nothing about
            # the task, so it is skipped (and counted) rather than paid for.
            state.empty += 1
            entry.update(objective=None, confusion=None, accepted=False, empty_proposal=True)
        entry["incumbent_objective"] = state.best.objective(s.lam)
        if (self.has_test and (step % s.test_every == 0 or step == s.steps)
                and state.tested != state.best.instruction):
            entry.update(self._test_entry(state.best.instruction, view), tested_instruction=state.best.instruction)
            state.tested = state.best.instruction
        entry["clips_scored"] = view.clips - clips_before  # what this step needed, in this run's view
        entry["seconds"] = time.perf_counter() - t0
        return entry

    def _run_result(self, m: int, r: int, state: _RunState, view: _RunView) -> RunResult:
        s, best = self.settings, state.best
        test = self._test_entry(best.instruction, view) if self.has_test else {}
        return RunResult(
            run=self._run_name(m, r), meta_model=self.meta_critics[m].name, restart=r, instruction=best.instruction,
            objective=best.objective(s.lam), confusion=best.confusion.as_dict(),
            test_objective=test.get("test_objective"), test_confusion=test.get("test_confusion"),
            accepted_steps=state.accepted, parse_failures=state.parse_failures,
            degenerate=best.confusion.tpr == 0.0, steps=s.steps, empty_proposals=state.empty,
            malformed=best.n_malformed, malformed_answers=state.malformed,
        )

    def _run_parallel(self, jobs: list[tuple[int, int]], bar) -> list[RunResult]:
        """The runs in ``parallel_runs`` threads; the results in job order. The first failure (a backend error,
        an interrupt) stops the other runs before their next step and is raised; every log stays resumable."""
        stop = threading.Event()
        with ThreadPoolExecutor(max_workers=min(self.parallel_runs, len(jobs)), thread_name_prefix="d2r-run") as pool:
            futures = [pool.submit(self.run_one, m, r, bar, stop=stop) for m, r in jobs]
            try:
                wait(futures, return_when=FIRST_EXCEPTION)
                failed = next((f for f in futures if f.done() and not f.cancelled() and f.exception()), None)
                if failed is not None:
                    raise failed.exception()
                return [f.result() for f in futures]
            except BaseException:
                stop.set()
                for f in futures:
                    f.cancel()
                raise

    def run(self, *, lock: RunDirectoryLock | None = None) -> OptimizationResult:
        """All runs (resuming any that are partly done), then ``best.json``; the run directory is locked for the
        whole run (:class:`~torchrl_d2r.optim.run_lock.RunDirectoryLock`: a second process is refused).

        Keyword Args:
            lock: the lock on ``run_dir``, already taken by the caller (``d2r optimize`` takes it before it loads
                any model, so that a busy directory is refused at once); ``None``: ``run`` takes it.

        Raises:
            RunDirectoryBusy: another process holds the run directory (nothing is written).
            ValueError: ``lock`` is not taken, or is on another directory.
        """
        if lock is None:
            with RunDirectoryLock(self.run_dir):
                return self._run_locked()
        if not lock.holds(self.run_dir):
            raise ValueError(f"Demo2RewardOptimizer.run: lock must be a taken lock on {self.run_dir} (got one on "
                             f"{lock.run_dir}, {'taken' if lock.held else 'not taken'}).")
        return self._run_locked()

    def _run_locked(self) -> OptimizationResult:
        s = self.settings
        self.run_dir.mkdir(parents=True, exist_ok=True)
        settings_path = self.files.settings
        meta_names = [m.name for m in self.meta_critics]
        config = {"settings": s.to_json(), "critic": self.critic.backend.name, "meta_critics": meta_names,
                  "initial_instruction": self.initial_instruction, "d_sub": repr(self.d_sub),
                  "demo_episodes": [d.episode_index for d in self.d_sub.demos],
                  "answer_rule": self.answer_rule.as_dict()}
        if settings_path.is_file():
            old = read_json(settings_path)
            if old != config:
                raise ValueError(f"{self.run_dir} holds a run with other settings; use a new run directory.")
        else:
            write_json(settings_path, config)
        total = len(self.meta_critics) * s.restarts * s.steps
        jobs = [(m, r) for m in range(len(self.meta_critics)) for r in range(s.restarts)]
        with tqdm(total=total, desc="Demo2Reward", disable=not self.progress) as bar:
            if self.parallel_runs == 1:
                runs = [self.run_one(m, r, bar) for m, r in jobs]
            else:
                runs = self._run_parallel(jobs, bar)
        key = (lambda x: x.test_objective) if s.select_by == "test" else (lambda x: x.objective)
        best = max(runs, key=key)  # ties: the first run
        initial = self.evaluate(self.initial_instruction)
        init = {"instruction": initial.instruction, "objective": initial.objective(s.lam),
                "confusion": initial.confusion.as_dict(), "malformed": initial.n_malformed}
        if self.has_test:
            init.update(self._test_entry(initial.instruction))
        malformed = {"optimize": best.malformed}
        if self.has_test:
            malformed["test"] = self.evaluate(best.instruction, "test").n_malformed
        result = OptimizationResult(
            instruction=best.instruction, best_run=best.run, objective=best.objective, confusion=best.confusion,
            test_objective=best.test_objective, test_confusion=best.test_confusion, initial=init, runs=runs,
            degenerate=best.degenerate, answer_rule=self.answer_rule.as_dict(), malformed=malformed,
            backend=backend_counters(self.critic.backend),
        )
        write_json(self.files.best, {**asdict(result), **config})
        return result
