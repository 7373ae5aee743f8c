"""Reward models compared on D_sub: confusion at each model's threshold and ROC AUC of its score (the paper's
baselines table; ``d2r evaluate --reward-model``)."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.critics.registry import get_reward_model, make_reward_model
from torchrl_d2r.data.prefix_clips import PrefixClipDataset, Split
from torchrl_d2r.optim.evaluate import _rule, fit_critic_caches, refuse_unanswered
from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.vlm.base import AnswerRule, VLMBackend

__all__ = ["RewardModelReport", "compare_reward_models", "evaluate_reward_model", "format_reward_model_table",
           "roc_auc"]


@dataclass
class RewardModelReport:
    """A reward model's results on one split of D_sub: confusion at its threshold, and ROC AUC of its score.

    Args:
        name: the model.
        split: the split (``"optimize[::K]"`` with a stride).
        confusion: decisions against labels, malformed answers counted by the model's answer rule.
        auc: ROC AUC of its score (clips without a score rank lowest).
        malformed: clips whose answer was malformed under the model's rule.
        objective: TNR + λ·TPR.
        rule: the answer rule's name.
    """

    name: str
    split: str
    confusion: Confusion
    auc: float
    malformed: int
    objective: float
    rule: str = "official"

    def as_dict(self) -> dict:
        return {"name": self.name, "split": self.split, "confusion": self.confusion.as_dict(), "auc": self.auc,
                "malformed": self.malformed, "answer_rule": self.rule, "objective": self.objective}


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC by the rank statistic (ties count one half); ``nan`` without both classes."""
    scores, labels = np.asarray(scores, float), np.asarray(labels, bool)
    pos, neg = scores[labels], scores[~labels]
    if not len(pos) or not len(neg):
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def evaluate_reward_model(model, d_sub: PrefixClipDataset, split: Split = "optimize", *, lam: float = 0.01,
                          chunk: int = 16, stride: int = 1, progress: bool = False) -> RewardModelReport:
    """Any reward model (:class:`~torchrl_d2r.critics.RewardModel`) on D_sub: each clip is sent as the demo's
    frames 0..t, which the model subsamples its own way (VLM-SD's 5 frames are exactly D_sub's clip), so
    binary and continuous models, full-video and final-frame ones, are compared on the same clips. Malformed
    answers follow the model's answer rule (``official``: an error for both classes; ``renormalize``: "no
    success") and are reported; clips the backend could not answer at all are refused (:class:`VLMError`), never
    counted. ``stride`` > 1 evaluates every stride-th clip only (a quick look; the report says so in ``split``).

    Args:
        model: the reward model.
        d_sub: the prefix clips.
        split: ``"optimize"`` or ``"test"``.

    Keyword Args:
        lam: λ of the objective.
        chunk: clips per call.
        stride: every ``stride``-th clip.
        progress: a progress bar.

    Examples:
        >>> evaluate_reward_model(VLMSuccessDetector(vlm, instruction=prompt), d_sub).as_dict()  # doctest: +SKIP
    """
    clips = d_sub.split(split)[::stride]
    if not clips:
        raise ValueError(f"evaluate_reward_model: the {split!r} split of D_sub is empty.")
    name = getattr(model, "name", type(model).__name__)
    rule = _rule(model)
    fit_critic_caches(model, d_sub)
    p, d, bad = [], [], []
    with tqdm(total=len(clips), desc=f"{name} on {split}", unit="clip", disable=not progress, leave=False) as bar:
        for start in range(0, len(clips), chunk):
            batch = clips[start:start + chunk]
            prefixes = [d_sub.demos[c.demo].images[d_sub.camera][: c.t + 1] for c in batch]
            out = model(prefixes, subsample=True)
            refuse_unanswered(out, f"evaluate_reward_model ({name})")
            p.append(out.p_success.numpy())
            d.append(out.decision.numpy())
            bad.append(out.malformed.numpy())
            bar.update(len(batch))
    p, d, bad = np.concatenate(p), np.concatenate(d), np.concatenate(bad)
    labels = np.array([c.label for c in clips], bool)
    confusion = Confusion.from_decisions(d, labels, errors=bad if rule.errors_count_against else None)
    where = split if stride == 1 else f"{split}[::{stride}]"
    return RewardModelReport(name, where, confusion, roc_auc(np.nan_to_num(p, nan=-1.0), labels), int(bad.sum()),
                             objective(confusion, lam), rule.mode)


def compare_reward_models(
    names: Sequence[str],
    backend: VLMBackend | None,
    d_sub: PrefixClipDataset,
    *,
    instruction: str,
    task: str,
    answer_rule: AnswerRule | str | None = None,
    real_robot: bool = False,
    seed: int = 0,
    lam: float = 0.01,
    stride: int = 1,
    s3d_files: tuple[str, str] | None = None,
    progress: bool = True,
) -> list[RewardModelReport]:
    """Reward models of :data:`~torchrl_d2r.critics.REWARD_MODELS` by name, on the same D_sub clips, under one answer
    rule (``d2r evaluate --reward-model A --reward-model B ...``).

    The models that read an instruction (VLM-SD and its ablations; the registry says which) get ``instruction``, the
    others the task description ``task``. ICL and GVL show one
    optimization demo in context, drawn with ``seed`` (RoboCLIP's target video), and RoboCLIP normalizes its
    similarity on all of them.

    Args:
        names: the reward models, in table order.
        backend: the VLM they run on (``None`` only for ``roboclip``).
        d_sub: the clips; each model is evaluated on every non-empty split.

    Keyword Args:
        instruction: the VLM-SD instruction.
        task: the task in words.
        answer_rule: how every model's malformed answers count (default ``official``).
        real_robot: the VLM-SD prompts' robot wording.
        seed: which demo is in context, and GVL's shuffles.
        lam: λ of the objective.
        stride: every ``stride``-th clip only (a quick look).
        s3d_files: RoboCLIP's ``(s3d_howto100m.pth, s3d_dict.npy)``.
        progress: a progress bar per model and split.

    Returns:
        one :class:`RewardModelReport` per model and split, in that order (:func:`format_reward_model_table`
        prints them).

    Examples:
        >>> reports = compare_reward_models(["vlm-sd", "gvl"], vlm, d_sub, instruction=prompt,  # doctest: +SKIP
        ...                                 task="close the box")
        >>> print(format_reward_model_table(reports))  # doctest: +SKIP
    """
    rule = AnswerRule.of(answer_rule)
    rng = np.random.default_rng(seed)
    opt_demos = sorted({c.demo for c in d_sub.split("optimize")})
    demo = d_sub.demos[int(rng.choice(opt_demos))].images[d_sub.camera]
    demos = [d_sub.demos[i].images[d_sub.camera] for i in opt_demos]  # RoboCLIP's normalization
    rows = []
    for name in names:
        # a model that reads an instruction (VLM-SD and its ablations) gets the (optimized) one; the others read
        # the task description (each model's registered config says which)
        text = instruction if get_reward_model(name).config_class.text == "instruction" else task
        model = make_reward_model(name, backend, instruction=text, demo=demo, real_robot=real_robot, seed=seed,
                                  s3d_files=s3d_files, calibration_demos=demos)
        model.answer_rule = rule  # one rule for every model in the table
        for split in ("optimize", "test"):
            if d_sub.split(split):
                rows.append(evaluate_reward_model(model, d_sub, split, lam=lam, stride=stride, progress=progress))
    return rows


def format_reward_model_table(reports: Sequence[RewardModelReport]) -> str:
    """The reports of :func:`compare_reward_models` as a text table: confusion counts, TPR, TNR, FPR, AUC and
    malformed answers, one row per model and split."""
    lines = [f"{'reward model':<44}{'split':<14}{'TP':>5}{'FP':>5}{'TN':>5}{'FN':>5}{'TPR':>7}{'TNR':>7}{'FPR':>7}"
             f"{'AUC':>7}{'malformed':>10}"]
    for r in reports:
        c = r.confusion
        lines.append(f"{r.name[:43]:<44}{r.split:<14}{c.tp:>5}{c.fp:>5}{c.tn:>5}{c.fn:>5}{c.tpr:>7.3f}{c.tnr:>7.3f}"
                     f"{c.fpr:>7.3f}{r.auc:>7.3f}{r.malformed:>10}")
    return "\n".join(lines)
