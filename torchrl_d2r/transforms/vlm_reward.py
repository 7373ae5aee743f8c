"""The VLM critic as a TorchRL reward transform."""
from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Bounded, Composite, TensorSpec
from torchrl.envs.transforms import Transform

from torchrl_d2r.critics.frames import subsample_indices
from torchrl_d2r.critics.base import RewardModel
from torchrl_d2r.critics.presets import resolve_instruction
from torchrl_d2r.transforms._episode import (REWARD_TIMINGS, EpisodeState, RewardTiming, per_env, reset_mask,
                                             unit_reward_spec)
from torchrl_d2r.vlm.base import VLMError

__all__ = ["VLMRewardTransform"]


class VLMRewardTransform(EpisodeState, Transform):
    """Makes a VLM critic the environment's reward.

    The transform keeps the critic-camera frames of each running episode (one buffer per env of a
    batched env). In ``"episode_end"`` mode (the paper's setting) it scores an episode's clip when
    the episode ends (``done``) and writes the critic's decision as the reward of that last step, 0 on
    the others; in ``"per_step"`` mode it scores the clip so far at every step (the paper's
    motivating example). All envs that finish in the same step are scored in one backend call.

    Besides the reward it writes ``p_success_key`` (P("1")), ``success_key`` (the decision) and
    ``scored_key`` (whether the critic scored this step); the env's own GT ``"success"`` is left
    untouched so the two can be compared. On replay-buffer samples of whole episodes (``[..., T]``,
    time last, an episode ending at each ``("next", "done")``) it relabels ``("next", reward)``.

    A malformed answer (under the critic's ``answer_rule``; ``official``, the default: any answer but exactly
    "0"/"1", or free text without the expected answer) is "no success": the reward's lower bound (0 for a
    binary critic), with ``malformed_key`` set and counted (``stats()["malformed"]``; a
    :class:`~torchrl_d2r.transforms.RewardHackingMonitor` after it counts it too). A clip the backend could not
    answer at all (server errors after retries) raises :class:`VLMError` by default; with
    ``on_unscored="mark"`` its reward and P("1") are ``nan`` and ``scored_key`` is ``False`` instead —
    never a silent 0.

    Its episode state (each running episode's frames) and counters are its own in a :meth:`clone` and are
    saved in ``state_dict()`` (the critic itself is not copied: a clone scores with the same model).

    Args:
        critic: a reward model (:class:`~torchrl_d2r.critics.RewardModel`: VLM-SD, its ablations, a baseline);
            binary ones reward their decision, continuous ones their value.
        in_keys: the critic-camera frames, ``uint8 [..., H, W, 3]`` (default ``["critic_pixels"]``).
        out_keys: the reward written (default ``["reward"]``).

    Keyword Args:
        instruction: the instruction (default: the critic's own); ``"preset:NAME"`` or
            ``preset(NAME)`` gives one of the paper's (:mod:`torchrl_d2r.critics.presets`).
        mode: ``"episode_end"`` or ``"per_step"``.
        done_key: what ends an episode.
        p_success_key, success_key, scored_key: the extra outputs.
        malformed_key: where a malformed answer is flagged (``bool``).
        on_unscored: ``"raise"`` or ``"mark"``.
        threshold: decide success where P("1") > ``threshold`` instead of at the critic's own threshold (a binary
            critic's reward is that decision; e.g. the one ``d2r evaluate --threshold auto`` chose on the demos).
            The critic is not changed: other transforms sharing it keep its threshold.
        score_in_env: ``False`` leaves the scoring to the replay-buffer path (:meth:`forward`): in an env the
            transform then never calls the critic and marks every episode end unscored (``nan`` reward,
            ``scored_key`` False), for :class:`~torchrl_d2r.rl.collectors.EpisodeLabelingCollector` to label the
            finished episodes in the trainer, many in one call. The attribute may be switched between episodes.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> env = TransformedEnv(make_env("metaworld/box-close", critic_pixels=True),  # doctest: +SKIP
        ...                      VLMRewardTransform(critic, instruction=preset("metaworld/box-close")))
    """

    def __init__(
        self,
        critic: RewardModel,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        *,
        instruction: str | None = None,
        mode: RewardTiming = "episode_end",
        done_key: NestedKey = "done",
        p_success_key: NestedKey = "vlm_p_success",
        success_key: NestedKey = "vlm_success",
        scored_key: NestedKey = "vlm_scored",
        malformed_key: NestedKey = "vlm_malformed",
        on_unscored: Literal["raise", "mark"] = "raise",
        score_in_env: bool = True,
        threshold: float | None = None,
    ) -> None:
        in_keys = list(in_keys) if in_keys is not None else ["critic_pixels"]
        out_keys = list(out_keys) if out_keys is not None else ["reward"]
        if len(in_keys) != 1 or len(out_keys) != 1:
            raise ValueError(f"{type(self).__name__} takes one frame key and one reward key, "
                             f"got {in_keys}, {out_keys}.")
        if mode not in REWARD_TIMINGS:
            raise ValueError(f"{type(self).__name__}: mode must be 'episode_end' or 'per_step', got {mode!r}.")
        if on_unscored not in ("raise", "mark"):
            raise ValueError(f"{type(self).__name__}: on_unscored must be 'raise' or 'mark', got {on_unscored!r}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.critic = critic
        self.instruction = resolve_instruction(instruction) if instruction is not None else critic.instruction
        if not self.instruction:
            raise ValueError(f"{type(self).__name__}: no instruction; pass instruction= or set it on the critic.")
        self.mode = mode
        self.done_key = done_key
        self.p_success_key = p_success_key
        self.success_key = success_key
        self.scored_key = scored_key
        self.malformed_key = malformed_key
        self.on_unscored = on_unscored
        self.score_in_env = bool(score_in_env)
        if threshold is not None and not 0.0 <= float(threshold) <= 1.0:
            raise ValueError(f"{type(self).__name__}: threshold is a probability P(\"1\"), in [0, 1]; got {threshold}.")
        self.threshold = None if threshold is None else float(threshold)
        self._episode_frames: list[list[np.ndarray]] = []
        self.counters = {"calls": 0, "clips_scored": 0, "episodes_scored": 0, "unscored": 0, "malformed": 0,
                         "seconds": 0.0}

    _state_attrs = ("_episode_frames", "counters")

    # ---- counters -------------------------------------------------------------------------------
    def stats(self) -> dict[str, float]:
        """The transform's counters and its backend's (calls, clips, malformed answers, retries, time)."""
        backend = getattr(self.critic, "backend", None)  # None for a model without a VLM (RoboCLIP)
        backend = {f"backend_{k}": v for k, v in backend.stats.as_dict().items()} if backend is not None else {}
        return {**self.counters, **backend}

    def log_stats(self, logger, step: int, prefix: str = "vlm_reward") -> None:
        """Writes :meth:`stats` to a TorchRL logger (``torchrl.record.loggers``) as ``<prefix>/<name>``."""
        for key, value in self.stats().items():
            logger.log_scalar(f"{prefix}/{key}", float(value), step=step)

    # ---- scoring --------------------------------------------------------------------------------
    def _check_rendered(self, clips: list[np.ndarray]) -> None:
        # An env rendering the critic camera on demand writes zeros at the steps it skips: a clip that would
        # show one is a misconfiguration (e.g. per-step rewards), never something to score.
        for clip in clips:
            k = self.critic.num_frames
            idx = list(range(len(clip))) if k is None else list(subsample_indices(len(clip), k))
            if not np.asarray(clip)[idx].reshape(len(idx), -1).any(-1).all():
                raise ValueError(
                    f"{type(self).__name__}: a frame the critic reads is blank — the env renders the critic camera "
                    "only at some steps (make_env(critic_frames=<frame indices>)), which suits episode-end rewards "
                    "over whole fixed-length episodes only. Use critic_frames='all' here.")

    def _score(self, clips: list[np.ndarray]) -> tuple[torch.Tensor, ...]:
        """Reward, P(success), decision, scored flag and malformed flag per clip."""
        self._check_rendered(clips)
        start = time.perf_counter()
        out = self.critic(clips, self.instruction)
        self.counters["calls"] += 1
        self.counters["seconds"] += time.perf_counter() - start
        answered, malformed = out.answered, out.malformed & out.answered
        self.counters["clips_scored"] += int(answered.sum())
        self.counters["malformed"] += int(malformed.sum())
        if not bool(answered.all()):
            bad = [out.results[i].error for i in out.unanswered]
            self.counters["unscored"] += len(bad)
            if self.on_unscored == "raise":
                raise VLMError(
                    f"{type(self).__name__}: {len(bad)} of {len(clips)} clips could not be scored: "
                    f"{'; '.join(str(b) for b in bad[:3])}. Fix the backend, or pass on_unscored='mark' to write "
                    f"nan rewards flagged by {self.scored_key!r} instead."
                )
        low = float(getattr(self.critic, "reward_range", (0.0, 1.0))[0])
        decision = out.decision
        if self.threshold is not None:  # the critic's scores, decided at this transform's threshold
            decision = out.decided_at(self.threshold)
        binary = getattr(self.critic, "binary", True)
        # the decision for binary critics, the value for continuous ones
        reward = decision.float() if binary and self.threshold is not None else out.reward.float().clone()
        reward[malformed] = low  # a malformed answer is "no success" (the official rule; the decision is 0 too)
        reward[~answered] = float("nan")
        p = out.p_success.clone()
        p[malformed & torch.isnan(p)] = 0.0  # no P("1") in the answer: no success
        return reward, p, decision & out.scored & ~malformed, answered, malformed

    def _write(self, td: TensorDictBase, reward, p, success, scored, malformed) -> TensorDictBase:
        shape = (*td.batch_size, 1)
        if reward is not None:  # no reward at reset
            td.set(self.out_keys[0], reward.reshape(shape).to(td.device))
        td.set(self.p_success_key, p.reshape(shape).to(td.device))
        td.set(self.success_key, success.reshape(shape).to(td.device))
        td.set(self.scored_key, scored.reshape(shape).to(td.device))
        td.set(self.malformed_key, malformed.reshape(shape).to(td.device))
        return td

    # ---- env path -------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        frames = per_env(self, tensordict_reset, self.in_keys[0])
        n = frames.shape[0]
        if len(self._episode_frames) != n:
            self._episode_frames = [[] for _ in range(n)]
        for i in torch.nonzero(reset_mask(tensordict, n)).flatten().tolist():
            self._episode_frames[i] = [frames[i].cpu().numpy()]
        zeros = torch.zeros(n)
        return self._write(tensordict_reset, None, zeros, zeros.bool(), zeros.bool(), zeros.bool())

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        frames = per_env(self, next_tensordict, self.in_keys[0])
        n = frames.shape[0]
        if len(self._episode_frames) != n:
            raise RuntimeError(f"{type(self).__name__}: step before reset; reset the env first.")
        done = per_env(self, next_tensordict, self.done_key).reshape(n, -1).any(-1).cpu()
        if self.score_in_env:  # otherwise the frames are read back from the stored data
            for i in range(n):
                self._episode_frames[i].append(frames[i].cpu().numpy())
        todo = torch.arange(n) if self.mode == "per_step" else torch.nonzero(done).flatten()
        reward, p = torch.zeros(n), torch.zeros(n)
        success, scored = torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool)
        malformed = torch.zeros(n, dtype=torch.bool)
        if len(todo) and not self.score_in_env:  # labeled later, from the stored frames (never a silent 0)
            reward[todo], p[todo] = float("nan"), float("nan")
        elif len(todo):
            clips = [np.stack(self._episode_frames[i]) for i in todo.tolist()]
            r, pp, dec, sc, bad = self._score(clips)
            reward[todo], p[todo], scored[todo], success[todo], malformed[todo] = r, pp, sc, dec, bad
            self.counters["episodes_scored"] += int(done[todo].sum())
        return self._write(next_tensordict, reward, p, success, scored, malformed)

    # ---- replay-buffer path: relabel whole episodes --------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabels ``("next", reward)`` of a ``[..., T]`` sample of whole episodes (time last)."""
        if tensordict.ndim == 0:
            raise ValueError(f"{type(self).__name__}: relabeling needs a time dimension ([..., T]).")
        td = tensordict.reshape(-1, tensordict.shape[-1]) if tensordict.ndim > 1 else tensordict.unsqueeze(0)
        first = td.get(self.in_keys[0])
        nxt = td.get(("next", self.in_keys[0]))
        done = td.get(("next", self.done_key)).reshape(*td.shape, -1).any(-1)
        B, T = td.shape
        reward, p = torch.zeros(B, T), torch.zeros(B, T)
        success, scored = torch.zeros(B, T, dtype=torch.bool), torch.zeros(B, T, dtype=torch.bool)
        malformed = torch.zeros(B, T, dtype=torch.bool)
        where, clips = [], []
        for b in range(B):
            start = 0
            for t in range(T):
                if self.mode == "per_step" or done[b, t]:
                    frames = torch.cat([first[b, start:start + 1], nxt[b, start:t + 1]]).cpu().numpy()
                    where.append((b, t))
                    clips.append(frames)
                if done[b, t]:
                    start = t + 1
        if clips:
            r, pp, dec, sc, bad = self._score(clips)
            bs, ts = torch.tensor([w[0] for w in where]), torch.tensor([w[1] for w in where])
            reward[bs, ts], p[bs, ts], scored[bs, ts] = r, pp, sc
            success[bs, ts], malformed[bs, ts] = dec, bad
            self.counters["episodes_scored"] += int(done[bs, ts].sum())
        out = self._write(td.get("next"), reward, p, success, scored, malformed)
        td.set("next", out)
        result = td.reshape(tensordict.shape) if tensordict.ndim > 1 else td.squeeze(0)
        tensordict.update(result)
        return tensordict

    # ---- specs ----------------------------------------------------------------------------------
    def transform_reward_spec(self, reward_spec: TensorSpec) -> TensorSpec:
        low, high = getattr(self.critic, "reward_range", (0.0, 1.0))
        return unit_reward_spec(reward_spec, self.out_keys[0], low, high)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, 1)
        device = observation_spec.device
        observation_spec[self.p_success_key] = Bounded(low=0.0, high=1.0, shape=shape, dtype=torch.float32,
                                                       device=device)
        observation_spec[self.success_key] = Binary(n=1, shape=shape, dtype=torch.bool, device=device)
        observation_spec[self.scored_key] = Binary(n=1, shape=shape, dtype=torch.bool, device=device)
        observation_spec[self.malformed_key] = Binary(n=1, shape=shape, dtype=torch.bool, device=device)
        return observation_spec

    def __repr__(self) -> str:
        backend = getattr(self.critic, "backend", None)  # None for a model without a VLM (RoboCLIP)
        backend = f", backend={backend.name!r}" if backend is not None else ""
        return (f"{type(self).__name__}(critic={type(self.critic).__name__}{backend}, in_keys={self.in_keys}, "
                f"out_keys={self.out_keys}, mode={self.mode!r}"
                + ("" if self.threshold is None else f", threshold={self.threshold:g}") + ")")
