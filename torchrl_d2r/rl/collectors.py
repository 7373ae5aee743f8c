"""Collection that does not stall on the critic: TorchRL's single, multi-process and Ray collectors, and
episode-end VLM labels given in the trainer process.

Two ways to keep env workers from waiting on the VLM at every episode end:

- **in the workers** (``label_in="worker"``): each worker env carries its own
  :class:`~torchrl_d2r.transforms.VLMRewardTransform`, all of them clients of one server. While one worker waits
  for its episode's answer the others step, and their requests are in flight together (a batching server fills
  its batch).
- **in the trainer** (``label_in="trainer"``): the workers only render the critic camera; the trainer labels the
  finished episodes of each batch in one backend call through the transform's replay-buffer relabel path
  (:meth:`VLMRewardTransform.forward`). With an asynchronous collector the workers never wait for the VLM.

:class:`EpisodeLabelingCollector` wraps any TorchRL collector and yields whole, labeled episodes. An episode
the server could not answer (it failed after the client's retries) is held back and sent again with the next
batch, so that when the server fails and recovers no episode is lost and none is labeled twice.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, Literal

import torch
from tensordict import TensorDictBase

from torchrl_d2r.extras import require
from torchrl_d2r.vlm.base import VLMError

__all__ = ["COLLECTOR_KINDS", "LABEL_SIDES", "CollectorKind", "LabelSide", "make_collector",
           "EpisodeLabelingCollector", "split_episodes", "worker_env_fns"]

CollectorKind = Literal["sync", "multi_sync", "multi_async", "ray"]
LabelSide = Literal["worker", "trainer"]
COLLECTOR_KINDS: tuple[str, ...] = ("sync", "multi_sync", "multi_async", "ray")
LABEL_SIDES: tuple[str, ...] = ("worker", "trainer")

#: Ray's local instance: no dashboard (it would need ray[default] and a port), quiet workers.
DEFAULT_RAY_INIT = {"include_dashboard": False, "ignore_reinit_error": True, "log_to_driver": False}


def _check_kind(kind: str, num_workers: int) -> None:
    if kind not in COLLECTOR_KINDS:
        raise ValueError(f"make_collector: kind must be one of {COLLECTOR_KINDS}, got {kind!r}.")
    if int(num_workers) < 1:
        raise ValueError(f"make_collector: num_workers must be >= 1, got {num_workers}.")
    if kind == "sync" and num_workers != 1:
        raise ValueError(f"make_collector: kind='sync' steps one env in this process, but num_workers={num_workers}; "
                         "use kind='multi_sync', 'multi_async' or 'ray' for several workers.")


def make_collector(
    create_env_fn,
    policy=None,
    *,
    kind: CollectorKind = "sync",
    num_workers: int = 1,
    frames_per_batch: int,
    total_frames: int = -1,
    init_random_frames: int = 0,
    policy_device: torch.device | str | None = None,
    env_device: torch.device | str | None = None,
    storing_device: torch.device | str | None = None,
    ray_init_config: dict[str, Any] | None = None,
    ray_remote_config: dict[str, Any] | None = None,
):
    """A TorchRL collector of ``kind`` over ``num_workers`` envs.

    ``frames_per_batch`` is the number of frames of every batch the collector yields, whatever the kind:
    ``multi_sync`` splits it among its workers (each batch holds every worker's share), ``multi_async`` and
    ``ray`` yield one worker's batch of that size at a time. The policy's weights reach the workers before each
    of their batches (``update_at_each_batch``; in ``sync`` the env uses the policy object itself).

    Args:
        create_env_fn: ``sync``: an env, or a callable building one. Other kinds: a callable building one worker's
            env (every worker gets the same one: give them different seeds with a list), or a list of
            ``num_workers`` callables. Each is called in its worker (spawned processes, Ray actors), so it
            must be picklable (module-level functions, ``functools.partial``) and build its own VLM client.
        policy: the acting policy (``None``: random actions).

    Keyword Args:
        kind: ``"sync"`` (:class:`~torchrl.collectors.Collector`, this process), ``"multi_sync"``
            (:class:`~torchrl.collectors.MultiSyncCollector`), ``"multi_async"``
            (:class:`~torchrl.collectors.MultiAsyncCollector`) or ``"ray"``
            (:class:`~torchrl.collectors.distributed.RayCollector`; needs the ``distributed`` extra).
        num_workers: env workers (1 for ``sync``).
        frames_per_batch: frames per yielded batch.
        total_frames: frames in all (``-1``: endless).
        init_random_frames: frames of random actions first.
        policy_device, env_device, storing_device: as for TorchRL's collectors.
        ray_init_config: ``ray.init`` arguments (``ray``; default: a local instance, no dashboard). Pass
            ``{"address": "auto"}`` to join a running cluster (``docs/performance.md``).
        ray_remote_config: the resources of each remote collector (``ray``; default one CPU each, and a share
            of a GPU where there is one).

    Returns:
        The collector (iterate it; call ``shutdown()`` at the end).

    Raises:
        ValueError: an unknown kind, or several workers for ``sync``.
        ImportError: ``kind="ray"`` without ray installed (names the extra).

    Examples:
        >>> from torchrl_d2r.envs import make_env
        >>> collector = make_collector(make_env("metaworld/assembly", max_steps=10), frames_per_batch=10,
        ...                            total_frames=20)
        >>> [b.numel() for b in collector]
        [10, 10]
        >>> collector.shutdown()
    """
    from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector

    _check_kind(kind, num_workers)
    devices = dict(policy_device=policy_device, env_device=env_device, storing_device=storing_device)
    # the policies here are not recurrent: torchrl 0.14 would otherwise warn on every one that it "needs" an
    # InitTracker, and from v0.15 append one, changing the env's specs under the user
    common = dict(frames_per_batch=frames_per_batch, total_frames=total_frames,
                  init_random_frames=init_random_frames, auto_register_policy_transforms=False)
    if kind == "sync":
        env = create_env_fn[0] if isinstance(create_env_fn, (list, tuple)) else create_env_fn
        return Collector(env, policy, **common, **devices)
    fns = list(create_env_fn) if isinstance(create_env_fn, (list, tuple)) else [create_env_fn] * num_workers
    if len(fns) != num_workers:
        raise ValueError(f"make_collector: {len(fns)} env callables for num_workers={num_workers}; give one "
                         "callable, or one per worker.")
    # the policy's weights go to the workers before each of their batches (a policy without weights has none)
    has_weights = isinstance(policy, torch.nn.Module) and any(True for _ in policy.parameters())
    if kind in ("multi_sync", "multi_async"):
        cls = MultiSyncCollector if kind == "multi_sync" else MultiAsyncCollector
        extra = {"cat_results": "stack"} if kind == "multi_sync" else {}
        return cls(fns, policy, **common, **devices, update_at_each_batch=has_weights, **extra)
    require("ray", what="make_collector(kind='ray')")
    from torchrl.collectors.distributed import RayCollector
    init = {**DEFAULT_RAY_INIT, **(ray_init_config or {})}
    if not init.get("address"):  # a local instance: room for every remote collector, or they would never start
        import os

        init.setdefault("num_cpus", max(os.cpu_count() or 1, num_workers))
    remote = {"num_cpus": 1, **(ray_remote_config or {})}
    if torch.cuda.is_available():
        remote.setdefault("num_gpus", 1.0 / num_workers)
    return RayCollector(fns, policy, **{k: v for k, v in common.items() if k != "auto_register_policy_transforms"},
                        **devices, collector_class=Collector,
                        collector_kwargs={"auto_register_policy_transforms": False}, num_collectors=num_workers,
                        sync=False, ray_init_config=init, remote_configs=remote, update_after_each_batch=has_weights)


# ---- whole episodes out of collector batches ------------------------------------------------------

def _under_next(key) -> tuple:
    return ("next", key) if isinstance(key, str) else ("next", *key)


def split_episodes(batch: TensorDictBase, *, done_key=("next", "done"), traj_key=("collector", "traj_ids")):
    """A collector batch as time-contiguous runs of one trajectory each: ``[(traj_id, run, finished), ...]``.

    The batch is ``[T]`` (one env), or ``[..., T]`` (a stack of workers or of batched envs, time last); each
    row is cut where its trajectory id changes. ``finished`` says whether the run ends the episode.
    """
    if traj_key not in batch.keys(True):
        raise KeyError(f"split_episodes: {traj_key!r} not in the batch; it comes from a TorchRL collector.")
    rows = batch.reshape(-1, batch.shape[-1]) if batch.ndim > 1 else batch.unsqueeze(0)
    out = []
    for row in rows.unbind(0):
        ids = row.get(traj_key).reshape(-1)
        done = row.get(done_key).reshape(row.shape[0], -1).any(-1)
        valid = ids >= 0  # preempted frames carry id -1
        cuts = torch.nonzero(ids[1:] != ids[:-1]).flatten().add(1).tolist()
        for start, end in zip([0, *cuts], [*cuts, ids.numel()]):
            if not bool(valid[start]):
                continue
            out.append((int(ids[start]), row[start:end], bool(done[end - 1])))
    return out


class EpisodeLabelingCollector:
    """Wraps a TorchRL collector: yields whole episodes with their episode-end VLM labels.

    Each batch of the wrapped collector is cut into episodes (an episode split over two batches, or over a
    worker's consecutive batches, is joined). A finished episode that carries no label yet — the workers ran no
    critic (``label_in="trainer"``), or the server could not answer it (``scored_key`` False: the worker's
    transform was built with ``on_unscored="mark"``) — is labeled by ``labeler`` (the
    :class:`~torchrl_d2r.transforms.VLMRewardTransform` of the trainer), all of a batch's such episodes in one
    backend call. One the server still cannot answer is kept and sent again with the next batch (at the end, once
    more): no episode is lost, none is labeled twice, and every yielded episode has its label. ``max_pending``
    bounds how many may wait: past it the server is taken as down for good (:class:`VLMError`).

    Each yielded batch is the labeled episodes of one or more collector batches, concatenated along time
    (``[sum of their lengths]``), in the order they finished; a collector batch that finished no labelable
    episode yields nothing. With ``monitor`` (a :class:`~torchrl_d2r.transforms.RewardHackingMonitor`) the
    episodes are counted in this process too: all of them (``count="all"``: the workers' own monitors are out of
    reach), or only those labeled here (``count="labeled"``: the env is this process's and its monitor counted
    the rest; it skips unscored episodes).

    Without a ``labeler`` (GT or confusion-model rewards) it only joins episodes and counts them.

    Args:
        collector: a TorchRL collector (e.g. from :func:`make_collector`).

    Keyword Args:
        labeler: the trainer's VLM reward transform (``None``: the rewards come from the envs).
        monitor: a monitor to count the episodes into.
        count: ``"all"`` or ``"labeled"`` (see above).
        max_pending: finished episodes that may wait for a label before :class:`VLMError` (default 64).
        scored_key: the flag the reward transform writes (``("next", ...)``).

    Examples:
        >>> collector = EpisodeLabelingCollector(make_collector(env_fns, kind="multi_async",  # doctest: +SKIP
        ...                                      num_workers=2, frames_per_batch=100), labeler=transform)
        >>> for episodes in collector:  # doctest: +SKIP
        ...     rb.extend(episodes)
    """

    def __init__(self, collector, *, labeler=None, monitor=None, count: Literal["all", "labeled"] = "all",
                 max_pending: int = 64, scored_key="vlm_scored") -> None:
        if count not in ("all", "labeled"):
            raise ValueError(f"{type(self).__name__}: count must be 'all' or 'labeled', got {count!r}.")
        if max_pending < 1:
            raise ValueError(f"{type(self).__name__}: max_pending must be >= 1, got {max_pending}.")
        self.collector = collector
        self.labeler = labeler
        self.monitor = monitor
        self.count = count
        self.max_pending = int(max_pending)
        self.scored_key = _under_next(scored_key)
        self._partial: dict[int, list[TensorDictBase]] = {}  # trajectory id -> its runs so far
        self._pending: list[TensorDictBase] = []  # finished episodes waiting for a label, in order
        self.counters = {"episodes": 0, "labeled_here": 0, "label_calls": 0, "unscored_retries": 0}

    @property
    def pending(self) -> int:
        """Finished episodes waiting for a label."""
        return len(self._pending)

    # ---- labeling --------------------------------------------------------------------------------
    def _unlabeled_steps(self, episode: TensorDictBase) -> torch.Tensor:
        scored = episode.get(self.scored_key, None)
        if scored is None:
            return torch.ones(episode.shape[0], dtype=torch.bool)
        return ~scored.reshape(episode.shape[0], -1).all(-1)

    def _needs_label(self, episode: TensorDictBase) -> bool:
        if self.labeler is None:
            return False
        steps = self._unlabeled_steps(episode)
        # episode-end labels are read at the last step; a per-step labeler must have every step scored
        return bool(steps.any()) if self.labeler.mode == "per_step" else bool(steps[-1])

    def _label_pending(self) -> list[TensorDictBase]:
        """Labels every pending episode in one call; returns those labeled (the others stay pending)."""
        if not self._pending:
            return []
        episodes, self._pending = self._pending, []
        was_unlabeled = [self._unlabeled_steps(e) for e in episodes]
        lengths = [e.shape[0] for e in episodes]
        # the labels are written anew for every step: drop those of an earlier, failed try so all episodes match
        t = self.labeler
        stale = [_under_next(k) for k in (t.p_success_key, t.success_key, t.scored_key, t.malformed_key)]
        joined = torch.cat([e.exclude(*stale) for e in episodes], 0)
        try:
            # the relabel path: every episode of the row in one call (it writes into the [1, N] view it is given)
            joined = self.labeler(joined.unsqueeze(0)).squeeze(0)
        except VLMError:
            self._pending = episodes  # an error a retry may not fix: keep them all, let it propagate
            raise
        self.counters["label_calls"] += 1
        done, ready = [], []
        for episode, before in zip(joined.split(lengths, 0), was_unlabeled):
            if self._needs_label(episode):
                self.counters["unscored_retries"] += 1
                self._pending.append(episode)
                continue
            self.counters["labeled_here"] += 1
            ready.append(episode)
            done.append((episode, before))
        if self.monitor is not None and self.count == "labeled":
            for episode, before in done:  # count exactly the steps the env's monitor skipped
                self.monitor._step(None, episode[before].get("next"))
        return ready

    # ---- iteration -------------------------------------------------------------------------------
    def _finished(self, batch: TensorDictBase) -> list[TensorDictBase]:
        out = []
        for traj, run, finished in split_episodes(batch):
            parts = self._partial.pop(traj, [])
            parts.append(run)
            if finished:
                out.append(parts[0] if len(parts) == 1 else torch.cat(parts, 0))
            else:
                self._partial[traj] = parts
        return out

    def _emit(self, episodes: list[TensorDictBase]) -> TensorDictBase | None:
        ready = []
        for episode in episodes:
            if self._needs_label(episode):
                self._pending.append(episode)
            else:
                ready.append(episode)
        ready += self._label_pending()
        if len(self._pending) > self.max_pending:
            raise VLMError(f"{type(self).__name__}: {len(self._pending)} finished episodes could not be labeled "
                           f"(more than max_pending={self.max_pending}): the critic's server has been failing for "
                           "that long. Check the server; raise max_pending to wait longer.")
        if not ready:
            return None
        self.counters["episodes"] += len(ready)
        if self.monitor is not None and self.count == "all":
            for episode in ready:
                self.monitor._step(None, episode.get("next"))
        return ready[0] if len(ready) == 1 else torch.cat(ready, 0)

    def __iter__(self) -> Iterator[TensorDictBase]:
        for batch in self.collector:
            out = self._emit(self._finished(batch))
            if out is not None:
                yield out
        if self._pending:  # the collector is done: one more try for the episodes still waiting
            out = self._emit([])
            if out is not None:
                yield out
            if self._pending:
                raise VLMError(f"{type(self).__name__}: {len(self._pending)} finished episodes could not be "
                               "labeled: the critic's server did not answer them, even at the end of collection.")

    def shutdown(self) -> None:
        """Shuts the wrapped collector down."""
        self.collector.shutdown()

    def __getattr__(self, name: str):
        # everything else (update_policy_weights_, set_seed, state_dict, ...) is the wrapped collector's
        if name == "collector":
            raise AttributeError(name)
        return getattr(self.collector, name)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(collector={type(self.collector).__name__}, labeler={self.labeler!r}, "
                f"pending={self.pending})")


def worker_env_fns(factory: Callable[..., Any], num_workers: int, **kwargs) -> Sequence[Callable[[], Any]]:
    """``num_workers`` picklable callables ``factory(worker=i, **kwargs)`` (one env per worker, each its seed)."""
    import functools

    return [functools.partial(factory, worker=i, **kwargs) for i in range(num_workers)]
