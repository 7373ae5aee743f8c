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

from torchrl_d2r.transforms._episode import per_env, reset_mask, unit_reward_spec

__all__ = ["ConfusionModelReward", "RewardHackingMonitor"]


class ConfusionModelReward(Transform):
    """An episode-end binary reward with errors defined from the simulator's state.

    - ``"premature"``: fires on every true success (TPR 100 %) and also, with probability ``fp_rate``, on
      a failed episode in which the progress signal (e.g. MetaWorld's ``grasp_success``) was on at some
      step — the "grasped but not placed" false positives the paper observed with a plain VLM critic.
    - ``"strict"``: never fires without success (FPR 0) and misses each true success with probability
      ``fn_rate`` — the paper's optimized critic (TPR ≈ 69 %: ``fn_rate=0.31``).

    Success is the env's GT ``success`` at the episode's last step (what the VLM critic judges: the final
    frame). The reward is written at the last step, 0 elsewhere, with the decision in ``decision_key``.

    Args:
        kind: ``"premature"`` or ``"strict"``.
        in_keys: ``[success_key, progress_key]`` (default ``["success", ("info", "grasp_success")]``).
        out_keys: ``[reward_key]``.

    Keyword Args:
        fp_rate: premature's probability of firing on a failed episode with progress.
        fn_rate: strict's probability of missing a success.
        done_key: what ends an episode.
        decision_key: where the decision is written.
        seed: seeds the error draws.
    """

    def __init__(
        self,
        kind: Literal["premature", "strict"],
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        *,
        fp_rate: float = 1.0,
        fn_rate: float = 0.31,
        done_key: NestedKey = "done",
        decision_key: NestedKey = "critic_success",
        seed: int = 0,
    ) -> None:
        if kind not in ("premature", "strict"):
            raise ValueError(f"{type(self).__name__}: kind must be 'premature' or 'strict', got {kind!r}.")
        for name, rate in (("fp_rate", fp_rate), ("fn_rate", fn_rate)):
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"{type(self).__name__}: {name} must be in [0, 1], got {rate}.")
        in_keys = list(in_keys) if in_keys is not None else ["success", ("info", "grasp_success")]
        out_keys = list(out_keys) if out_keys is not None else ["reward"]
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.kind = kind
        self.fp_rate = fp_rate
        self.fn_rate = fn_rate
        self.done_key = done_key
        self.decision_key = decision_key
        self._generator = torch.Generator().manual_seed(seed)
        self._progress_seen: torch.Tensor | None = None

    def _flat(self, td: TensorDictBase, key: NestedKey) -> torch.Tensor:
        hint = ". For the premature critic, build the env with make_env(..., info_keys=('grasp_success',))."
        return per_env(self, td, key, hint).reshape(-1)

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = max(1, tensordict_reset.batch_size.numel())
        if self._progress_seen is None or self._progress_seen.numel() != n:
            self._progress_seen = torch.zeros(n, dtype=torch.bool)
        self._progress_seen[reset_mask(tensordict, n)] = False
        tensordict_reset.set(self.decision_key, torch.zeros(*tensordict_reset.batch_size, 1, dtype=torch.bool))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        success = self._flat(next_tensordict, self.in_keys[0]).bool().cpu()
        n = success.numel()
        if self._progress_seen is None or self._progress_seen.numel() != n:
            raise RuntimeError(f"{type(self).__name__}: step before reset; reset the env first.")
        if self.kind == "premature":
            self._progress_seen |= self._flat(next_tensordict, self.in_keys[1]).cpu() > 0.5
        done = self._flat(next_tensordict, self.done_key).bool().cpu()
        u = torch.rand(n, generator=self._generator)
        if self.kind == "premature":
            decision = success | (self._progress_seen & (u < self.fp_rate))
        else:
            decision = success & (u >= self.fn_rate)
        decision = decision & done
        shape = (*next_tensordict.batch_size, 1)
        next_tensordict.set(self.out_keys[0], decision.float().reshape(shape).to(next_tensordict.device))
        next_tensordict.set(self.decision_key, decision.reshape(shape).to(next_tensordict.device))
        return next_tensordict

    def transform_reward_spec(self, reward_spec: TensorSpec) -> TensorSpec:
        return unit_reward_spec(reward_spec, self.out_keys[0])

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.decision_key] = Binary(n=1, shape=(*observation_spec.shape, 1), dtype=torch.bool,
                                                     device=observation_spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kind={self.kind!r}, fp_rate={self.fp_rate}, fn_rate={self.fn_rate}, "
                f"in_keys={self.in_keys}, out_keys={self.out_keys})")


class RewardHackingMonitor(Transform):
    """Counts, per finished episode, the reward source's decision against GT success at the last step.

    Put it after the reward transform. ``rates()`` gives the running FPR/FNR of the reward actually trained on;
    ``log_stats`` writes them to a TorchRL logger. It changes nothing in the data.

    Args:
        in_keys: ``[reward_key, success_key]`` (default ``["reward", "success"]``).

    Keyword Args:
        done_key: what ends an episode.
        threshold: a reward above it counts as the source saying "success".
    """

    def __init__(self, in_keys: Sequence[NestedKey] | None = None, *, done_key: NestedKey = "done",
                 threshold: float = 0.5) -> None:
        super().__init__(in_keys=list(in_keys) if in_keys is not None else ["reward", "success"])
        self.done_key = done_key
        self.threshold = threshold
        self.counts = {"tp": 0, "fp": 0, "tn": 0, "fn": 0}

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        done = next_tensordict.get(self.done_key).reshape(-1).bool()
        if done.any():
            fired = (next_tensordict.get(self.in_keys[0]).reshape(-1) > self.threshold)[done]
            success = next_tensordict.get(self.in_keys[1]).reshape(-1).bool()[done]
            self.counts["tp"] += int((fired & success).sum())
            self.counts["fp"] += int((fired & ~success).sum())
            self.counts["tn"] += int((~fired & ~success).sum())
            self.counts["fn"] += int((~fired & success).sum())
        return next_tensordict

    def rates(self) -> dict[str, float]:
        """Episodes seen, FPR, FNR, and the fraction the source rewarded vs the true success rate."""
        c = self.counts
        neg, pos = c["fp"] + c["tn"], c["tp"] + c["fn"]
        n = neg + pos
        return {
            "episodes": n,
            "fpr": c["fp"] / neg if neg else 0.0,
            "fnr": c["fn"] / pos if pos else 0.0,
            "rewarded_rate": (c["tp"] + c["fp"]) / n if n else 0.0,
            "true_success_rate": pos / n if n else 0.0,
        }

    def log_stats(self, logger, step: int, prefix: str = "reward_monitor") -> None:
        for key, value in self.rates().items():
            logger.log_scalar(f"{prefix}/{key}", float(value), step=step)
