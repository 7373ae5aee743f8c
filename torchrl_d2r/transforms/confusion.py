"""Confusion-model critics and the reward-hacking monitor.

A confusion-model critic is a reward model whose errors are *defined* from the simulator's own state,
so the paper's claims about false positives and reward hacking can be tested with real RL and no VLM. They
are research tools, named as such: not VLMs, and never presented as one.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite, TensorSpec
from torchrl.envs.transforms import Transform

from torchrl_d2r.transforms._episode import (REWARD_TIMINGS, EpisodeState, RewardTiming, per_env, reset_mask,
                                             unit_reward_spec)

__all__ = ["CONFUSION_KINDS", "ConfusionModelReward", "RewardHackingMonitor"]

#: the kinds of :class:`ConfusionModelReward`
CONFUSION_KINDS = ("premature", "strict", "confusion")


class ConfusionModelReward(EpisodeState, Transform):
    """A binary reward with errors defined from the simulator's state.

    - ``"premature"``: fires on every true success (TPR 100 %) and also, with probability ``fp_rate``, on
      a failed episode in which the progress signal (e.g. MetaWorld's ``grasp_success``) was on at some
      step — the "grasped but not placed" false positives the paper observed with a plain VLM critic.
    - ``"strict"``: never fires without success (FPR 0) and misses each true success with probability
      ``fn_rate`` — the paper's optimized critic (TPR ≈ 69 %: ``fn_rate=0.31``).
    - ``"confusion"``: both errors at once: misses each true success with probability ``fn_rate`` and fires
      with probability ``fp_rate`` on a failed episode with progress — a critic at any measured
      (TPR, FPR), e.g. the paper's unoptimized Assemble-Nut critic (TPR 0.6 %, FPR 5.3 %).

    In ``mode="episode_end"`` (the paper's RL setup) success is the env's GT ``success`` at the episode's
    last step (what the VLM critic judges: the final frame); the reward is written at the last step, 0
    elsewhere. In ``mode="per_step"`` (the paper's motivating example, §3 / Fig. 2, where the VLM is queried
    at every step) the decision is made at every step from that step's state: premature fires where the
    progress flag is on *now* (holding the object counts, having held it does not), strict where the task
    is solved now. A VLM misjudges the same scene consistently, so per step the error draw is made once per
    episode, at reset: with probability ``fp_rate`` an episode's progress states all look like success
    (premature), with probability ``fn_rate`` its successes are all missed (strict). The decision is in
    ``decision_key`` at every step.

    Args:
        kind: ``"premature"``, ``"strict"`` or ``"confusion"``.
        in_keys: ``[success_key, progress_key]`` (default ``["success", ("info", "grasp_success")]``).
        out_keys: ``[reward_key]``.

    Keyword Args:
        mode: ``"episode_end"`` or ``"per_step"``.
        fp_rate: premature's (and confusion's) probability of firing on a failed episode with progress.
        fn_rate: strict's (and confusion's) probability of missing a success.
        progress_below: read the progress key as a distance: progress is ``value < progress_below`` (e.g.
            drawer-open's ``obj_to_target`` below 0.1 m: the drawer more than half open; success is below
            0.03). None (default): the key is a flag, progress is ``value > 0.5``.
        done_key: what ends an episode.
        decision_key: where the decision is written.
        seed: seeds the error draws (its own ``torch.Generator``). :meth:`set_seed` reseeds them; a
            :class:`~torchrl_d2r.transforms.SeedingTransformedEnv` calls it from ``env.set_seed``, so the workers
            of a ``ParallelEnv`` seeded with ``set_seed`` draw differently. ``set_seed(s)`` draws exactly what
            ``seed=s`` does.

    Its episode state (the generator, the progress seen, the per-episode draws) is its own in a
    :meth:`clone` and is saved in ``state_dict()``. It works in an env only: replay-buffer samples raise
    ``NotImplementedError``.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from torchrl_d2r.envs import make_env
        >>> base = make_env("metaworld/assembly", reward_mode="none", info_keys=("grasp_success",))
        >>> env = TransformedEnv(base, Compose(ConfusionModelReward("premature", fp_rate=0.26),
        ...                                    RewardHackingMonitor()))
        >>> td = env.rollout(100)
        >>> bool(td["next", "reward"][:-1].any())  # episode-end: nothing before the last step
        False
    """

    def __init__(
        self,
        kind: Literal["premature", "strict", "confusion"],
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        *,
        mode: RewardTiming = "episode_end",
        fp_rate: float = 1.0,
        fn_rate: float = 0.31,
        progress_below: float | None = None,
        done_key: NestedKey = "done",
        decision_key: NestedKey = "critic_success",
        seed: int = 0,
    ) -> None:
        if kind not in CONFUSION_KINDS:
            raise ValueError(f"{type(self).__name__}: kind must be one of {CONFUSION_KINDS}, got {kind!r}.")
        if mode not in REWARD_TIMINGS:
            raise ValueError(f"{type(self).__name__}: mode must be 'episode_end' or 'per_step', got {mode!r}.")
        for name, rate in (("fp_rate", fp_rate), ("fn_rate", fn_rate)):
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"{type(self).__name__}: {name} must be in [0, 1], got {rate}.")
        in_keys = list(in_keys) if in_keys is not None else ["success", ("info", "grasp_success")]
        out_keys = list(out_keys) if out_keys is not None else ["reward"]
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.kind = kind
        self.mode = mode
        self.fp_rate = fp_rate
        self.fn_rate = fn_rate
        self.progress_below = progress_below
        self.done_key = done_key
        self.decision_key = decision_key
        self.seed = seed
        self._generator = torch.Generator().manual_seed(seed)
        self._progress_seen: torch.Tensor | None = None
        self._episode_u: torch.Tensor | None = None  # per_step: the episode's error draw

    _state_attrs = ("_generator", "_progress_seen", "_episode_u")
    _env_only = True

    def set_seed(self, seed: int) -> None:
        """Reseeds the error draws: from here on they are those of ``ConfusionModelReward(..., seed=seed)``."""
        self.seed = int(seed)
        self._generator.manual_seed(self.seed)

    def _flat(self, td: TensorDictBase, key: NestedKey) -> torch.Tensor:
        hint = ". For the premature critic, build the env with make_env(..., info_keys=('grasp_success',))."
        return per_env(self, td, key, hint).reshape(-1)

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = max(1, tensordict_reset.batch_size.numel())
        if self._progress_seen is None or self._progress_seen.numel() != n:
            self._progress_seen = torch.zeros(n, dtype=torch.bool)
            self._episode_u = torch.zeros(n)
        mask = reset_mask(tensordict, n)
        self._progress_seen[mask] = False
        if self.mode == "per_step":
            self._episode_u[mask] = torch.rand(int(mask.sum()), generator=self._generator)
        tensordict_reset.set(self.decision_key, torch.zeros(*tensordict_reset.batch_size, 1, dtype=torch.bool))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        success = self._flat(next_tensordict, self.in_keys[0]).bool().cpu()
        n = success.numel()
        if self._progress_seen is None or self._progress_seen.numel() != n:
            raise RuntimeError(f"{type(self).__name__}: step before reset; reset the env first.")
        if self.mode == "per_step":
            decision = self._decide(success, self._progress_now(next_tensordict), self._episode_u)
        else:
            if self.kind != "strict":
                self._progress_seen |= self._progress_now(next_tensordict)
            done = self._flat(next_tensordict, self.done_key).bool().cpu()
            u = torch.rand(n, generator=self._generator)
            decision = self._decide(success, self._progress_seen, u) & done
        shape = (*next_tensordict.batch_size, 1)
        next_tensordict.set(self.out_keys[0], decision.float().reshape(shape).to(next_tensordict.device))
        next_tensordict.set(self.decision_key, decision.reshape(shape).to(next_tensordict.device))
        return next_tensordict

    def _progress_now(self, next_tensordict: TensorDictBase) -> torch.Tensor:
        if self.kind == "strict":
            return torch.zeros(0, dtype=torch.bool)  # strict never reads the progress flag
        value = self._flat(next_tensordict, self.in_keys[1]).cpu()
        return value < self.progress_below if self.progress_below is not None else value > 0.5

    def _decide(self, success: torch.Tensor, progress: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self.kind == "premature":
            return success | (progress & (u < self.fp_rate))
        if self.kind == "strict":
            return success & (u >= self.fn_rate)
        # one draw serves both errors: an episode is either a success or a failure
        return (success & (u >= self.fn_rate)) | (~success & progress & (u < self.fp_rate))

    def transform_reward_spec(self, reward_spec: TensorSpec) -> TensorSpec:
        return unit_reward_spec(reward_spec, self.out_keys[0])

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.decision_key] = Binary(n=1, shape=(*observation_spec.shape, 1), dtype=torch.bool,
                                                     device=observation_spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kind={self.kind!r}, mode={self.mode!r}, fp_rate={self.fp_rate}, "
                f"fn_rate={self.fn_rate}, progress_below={self.progress_below}, seed={self.seed}, "
                f"in_keys={self.in_keys}, "
                f"out_keys={self.out_keys})")


class RewardHackingMonitor(EpisodeState, Transform):
    """Counts the reward source's decisions against GT success: the running FPR/FNR of the reward trained on.

    Put it after the reward transform. By default it counts one decision per finished episode, the reward
    at its last step against GT success there (episode-end rewards); with ``every_step`` it counts every
    step's reward against that step's success (per-step rewards). ``rates()`` gives the running rates;
    ``log_stats`` writes them to a TorchRL logger. It changes nothing in the data.

    Behind a :class:`~torchrl_d2r.transforms.VLMRewardTransform` it also counts the critic's malformed answers
    at the counted steps (``malformed_key``; each was paid as "no success"): ``rates()["malformed"]`` and
    ``rates()["malformed_rate"]``. Without that key (GT or confusion-model rewards) both stay 0.

    Args:
        in_keys: ``[reward_key, success_key]`` (default ``["reward", "success"]``).

    Keyword Args:
        done_key: what ends an episode.
        threshold: a reward above it counts as the source saying "success".
        every_step: count every step, not only episode ends.
        malformed_key: the reward transform's malformed-answer flag.

    A ``nan`` reward (an episode the critic has not scored: ``on_unscored="mark"``) is not counted.

    Its counts are its own in a :meth:`clone` and saved in ``state_dict()``. It works in an env only:
    replay-buffer samples raise ``NotImplementedError``.
    """

    _state_attrs = ("counts", "malformed")
    _env_only = True

    def __init__(self, in_keys: Sequence[NestedKey] | None = None, *, done_key: NestedKey = "done",
                 threshold: float = 0.5, every_step: bool = False,
                 malformed_key: NestedKey = "vlm_malformed") -> None:
        super().__init__(in_keys=list(in_keys) if in_keys is not None else ["reward", "success"])
        self.done_key = done_key
        self.threshold = threshold
        self.every_step = every_step
        self.malformed_key = malformed_key
        self.counts = {"tp": 0, "fp": 0, "tn": 0, "fn": 0}
        self.malformed = 0  # the critic's malformed answers at counted steps (paid as "no success")

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        counted = next_tensordict.get(self.done_key).reshape(-1).bool()
        if self.every_step:
            counted = torch.ones_like(counted)
        # an unscored reward (nan: the critic's server failed, or the label comes later in the trainer) is no
        # decision yet; whoever labels it counts it then (EpisodeLabelingCollector)
        counted = counted & ~torch.isnan(next_tensordict.get(self.in_keys[0]).reshape(-1).float())
        if counted.any():
            fired = (next_tensordict.get(self.in_keys[0]).reshape(-1) > self.threshold)[counted]
            success = next_tensordict.get(self.in_keys[1]).reshape(-1).bool()[counted]
            self.counts["tp"] += int((fired & success).sum())
            self.counts["fp"] += int((fired & ~success).sum())
            self.counts["tn"] += int((~fired & ~success).sum())
            self.counts["fn"] += int((~fired & success).sum())
            malformed = next_tensordict.get(self.malformed_key, None)
            if malformed is not None:
                self.malformed += int(malformed.reshape(-1).bool()[counted].sum())
        return next_tensordict

    def rates(self) -> dict[str, float]:
        """Decisions counted (``episodes``; steps with ``every_step``), FPR, FNR, and the fraction the source
        rewarded vs the true success rate."""
        c = self.counts
        neg, pos = c["fp"] + c["tn"], c["tp"] + c["fn"]
        n = neg + pos
        return {
            "episodes": n,
            "fpr": c["fp"] / neg if neg else 0.0,
            "fnr": c["fn"] / pos if pos else 0.0,
            "rewarded_rate": (c["tp"] + c["fp"]) / n if n else 0.0,
            "true_success_rate": pos / n if n else 0.0,
            "malformed": self.malformed,
            "malformed_rate": self.malformed / n if n else 0.0,
        }

    def log_stats(self, logger, step: int, prefix: str = "reward_monitor") -> None:
        for key, value in self.rates().items():
            logger.log_scalar(f"{prefix}/{key}", float(value), step=step)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(in_keys={self.in_keys}, done_key={self.done_key!r}, "
                f"threshold={self.threshold}, every_step={self.every_step})")
