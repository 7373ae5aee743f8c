"""Collection with several env workers against one critic server: rewards identical to the single-env path
(worker-side and trainer-side labels), and no episode lost or labeled twice when the server fails and recovers."""
from __future__ import annotations

import functools
import threading
from collections.abc import Sequence

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv

from torchrl_d2r.rl.collectors import EpisodeLabelingCollector, make_collector, split_episodes
from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, VLMBackend, VLMError

T = 6  # steps per episode


class ClipEnv(EnvBase):
    """A seeded test double (not a simulator): each episode draws a level in [0, 1] from the env's generator; the
    critic frame at step t is ``20 + 200 * level * t / T`` bright, so every episode's clip is its own. The
    observation names the episode: ``[seed, episode index, t, level]``."""

    def __init__(self, seed: int = 0):
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite(observation=Unbounded((4,)),
                                          critic_pixels=Bounded(0, 255, (8, 8, 3), dtype=torch.uint8),
                                          success=Bounded(0, 1, (1,), dtype=torch.bool))
        self.action_spec = Bounded(-1.0, 1.0, (1,))
        self.reward_spec = Unbounded((1,))
        self.seed, self.episode, self._t, self._level = seed, -1, 0, 0.0
        self._rng = np.random.default_rng(seed)

    def _set_seed(self, seed):
        self._rng = np.random.default_rng(seed)

    def _obs(self):
        value = int(20 + 200 * self._level * self._t / T)
        return TensorDict({"observation": torch.tensor([self.seed, self.episode, self._t, self._level]).float(),
                           "critic_pixels": torch.full((8, 8, 3), value, dtype=torch.uint8),
                           "success": torch.tensor([self._level > 0.5])}, [])

    def _reset(self, tensordict=None, **kwargs):
        self.episode += 1
        self._t, self._level = 0, float(self._rng.random())
        out = self._obs()
        out.update({"done": torch.tensor([False]), "terminated": torch.tensor([False])})
        return out

    def _step(self, tensordict):
        self._t += 1
        out = self._obs()
        end = self._t >= T
        out.update({"reward": torch.zeros(1), "done": torch.tensor([end]), "terminated": torch.tensor([end])})
        return out


class FrameOrderBackend(VLMBackend):
    """A deterministic test double, not a VLM: P("1") is a position-weighted mean brightness of the clip's images
    (weights 1..k), so a missing, extra or reordered frame changes it."""

    @property
    def name(self) -> str:
        return "frame-order (test double)"

    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        out = []
        for q in queries:
            levels = np.array([np.asarray(im, np.float64).mean() / 255.0 for im in q.images])
            w = np.arange(1, len(levels) + 1)
            p = float((levels * w).sum() / w.sum())
            out.append(ScoreResult(p1=p, p0_raw=1 - p, p1_raw=p, answer="1" if p > 0.5 else "0"))
        return out

    def _generate(self, queries, sampling: SamplingParams) -> list[str]:
        raise NotImplementedError


def make_clip_env(url: str | None = None, *, worker: int = 0, score_in_env: bool = True, retries: int = 2):
    """Worker ``worker``'s env (seed 100 + worker), with the VLM reward transform on a client of ``url`` (none
    when ``url`` is None: the trainer labels). Module level, so spawned workers can build it."""
    env = ClipEnv(100 + worker)
    if url is None:
        return env
    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.transforms import VLMRewardTransform
    from torchrl_d2r.vlm import OpenAIVLM

    client = OpenAIVLM(url, retries=retries, backoff=0.01, timeout=5.0)
    critic = VLMSuccessDetector(client, instruction="is it bright?", image_size=8)
    return TransformedEnv(env, VLMRewardTransform(critic, on_unscored="mark", score_in_env=score_in_env))


def trainer_transform(backend_or_url, *, image_size: int = 8, **client):
    """The trainer's VLM reward transform on a backend, or on a client of a server URL (``client``: its settings,
    over a fast backoff and a 5 s timeout)."""
    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.transforms import VLMRewardTransform
    from torchrl_d2r.vlm import OpenAIVLM

    backend = OpenAIVLM(backend_or_url, **{"backoff": 0.01, "timeout": 5.0, **client}) \
        if isinstance(backend_or_url, str) else backend_or_url
    return VLMRewardTransform(VLMSuccessDetector(backend, instruction="is it bright?", image_size=image_size),
                              on_unscored="mark")


@pytest.fixture(scope="module")
def server():
    """The project's OpenAI-compatible server (``d2r serve``'s) over the frame-order double, on loopback."""
    from torchrl_d2r.vlm.server import make_server

    srv = make_server(FrameOrderBackend())
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/v1"
    srv.shutdown()
    srv.server_close()


def per_episode(batches) -> dict[tuple[int, int], tuple[float, float]]:
    """(seed, episode index) -> (reward, P(success)) at each finished episode's last step; each key once."""
    out = {}
    for batch in batches:
        flat = batch.reshape(-1)
        done = flat["next", "done"].reshape(-1)
        for obs, r, p in zip(flat["observation"][done], flat["next", "reward"][done].reshape(-1),
                             flat["next", "vlm_p_success"][done].reshape(-1)):
            key = (int(obs[0]), int(obs[1]))
            assert key not in out, f"episode {key} yielded twice"
            out[key] = (float(r), float(p))
    return out


def single_env_reference(url: str, workers: int, episodes: int) -> dict:
    """The single-env path: each worker's env (same seed) alone in a plain Collector, labeled in the env."""
    ref = {}
    for w in range(workers):
        collector = make_collector(make_clip_env(url, worker=w), frames_per_batch=T, total_frames=T * episodes)
        ref.update(per_episode(list(collector)))
        collector.shutdown()
    return ref


EPISODES = 4  # per worker


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["multi_sync", "multi_async", "sync"])
def test_rewards_equal_the_single_env_path(server, kind):
    """Two spawned workers against one server: worker 0 labels its episodes in its env (``label_in="worker"``),
    worker 1's transform leaves them to the trainer (``score_in_env=False``; the trainer labels them, as with
    ``label_in="trainer"``) — both paths in one run.
    Every episode's reward and P("1") equal those of the same env (same seed) labeled in a plain single-env
    collector; ``sync`` checks trainer-side labels of the one env in this process."""
    workers = 1 if kind == "sync" else 2
    ref = single_env_reference(server, workers, EPISODES)
    assert len(ref) == workers * EPISODES and len({p for _, p in ref.values()}) == len(ref)  # distinct clips
    if kind == "sync":
        fns = [functools.partial(make_clip_env, server, worker=0, score_in_env=False)]
    else:
        fns = [functools.partial(make_clip_env, server, worker=0),
               functools.partial(make_clip_env, server, worker=1, score_in_env=False)]
    # multi_sync splits a batch among the workers: 2 x 4 frames cuts every 6-step episode (joined across batches)
    fpb = 8 if kind == "multi_sync" else T
    inner = make_collector(fns[0]() if kind == "sync" else fns, kind=kind, num_workers=workers,
                           frames_per_batch=fpb, total_frames=fpb * 40)
    labeler = trainer_transform(server)
    collector = EpisodeLabelingCollector(inner, labeler=labeler)
    got = {}
    try:
        for batch in collector:
            assert batch["next", "done"].reshape(-1)[-1]  # whole episodes only
            got.update({k: v for k, v in per_episode([batch]).items() if k[1] < EPISODES})
            if len(got) == len(ref):
                break
    finally:
        collector.shutdown()
    assert got == ref  # same episodes, same reward and P("1"), whichever process labeled them
    assert labeler.counters["calls"] == collector.counters["label_calls"] > 0 and collector.pending == 0
    # the trainer labeled the critic-less worker's episodes (all of them, for sync), never worker 0's
    assert collector.counters["labeled_here"] >= EPISODES and labeler.counters["episodes_scored"] == \
        collector.counters["labeled_here"]


def test_split_episodes_cuts_rows_at_trajectory_changes():
    td = TensorDict({"collector": {"traj_ids": torch.tensor([[3, 3, 4, 4], [7, 8, 8, 8]])},
                     "next": {"done": torch.tensor([[0, 1, 0, 0], [1, 0, 0, 1]]).bool().unsqueeze(-1)}}, [2, 4])
    runs = [(traj, run.shape[0], finished) for traj, run, finished in split_episodes(td)]
    assert runs == [(3, 2, True), (4, 2, False), (7, 1, True), (8, 3, True)]


# ---- the server fails and recovers -------------------------------------------------------------

def _clip_of(request) -> tuple:
    return tuple(c["image_url"]["url"] for c in request["messages"][-1]["content"] if c["type"] == "image_url")


@pytest.mark.parametrize("label_in", ["trainer", "worker"])
def test_no_episode_lost_or_labeled_twice_when_the_server_fails_and_recovers(label_in):
    """The fault server of the client tests. 3 batches of 3 episodes; while batch 2 is collected and labeled the
    server answers HTTP 500 to every try (3 per clip), then it recovers. Batch 2's episodes wait and go out again
    with batch 3's: every episode is yielded once, with the answer the server gave for its own clip, and the
    server answered each clip once."""
    from test_server_backend import FaultServer

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.transforms import RewardHackingMonitor, VLMRewardTransform
    from torchrl_d2r.vlm import OpenAIVLM
    from torchrl.envs import Compose

    answers = iter(np.linspace(0.05, 0.95, 9).round(3).tolist())  # a distinct P("1") per answered request
    ok = lambda n: [f"ok:{next(answers)}" for _ in range(n)]  # noqa: E731
    fail = ["http:500"] * 9  # 3 clips x 3 tries
    if label_in == "trainer":  # batch 1: 3 labels; batch 2: all fail; batch 3: its 3 and the 3 waiting
        script = ok(3) + fail + ok(6)
    else:  # the env scores batch 1; batch 2 fails in the env, then again in the trainer; batch 3: env, trainer
        script = ok(3) + fail + fail + ok(3) + ok(3)
    srv = FaultServer(script)
    kinds = list(script)

    def critic():
        return VLMSuccessDetector(OpenAIVLM(srv.url, retries=2, backoff=0.01, timeout=5.0, concurrency=1),
                                  instruction="is it bright?", image_size=8)

    try:
        labeler = VLMRewardTransform(critic(), on_unscored="mark")
        monitor = RewardHackingMonitor()
        if label_in == "trainer":
            env = ClipEnv(7)
            wrapped = dict(monitor=monitor, count="all")
        else:
            env = TransformedEnv(ClipEnv(7), Compose(VLMRewardTransform(critic(), on_unscored="mark"), monitor))
            wrapped = dict(monitor=monitor, count="labeled")
        inner = make_collector(env, frames_per_batch=3 * T, total_frames=9 * T)
        collector = EpisodeLabelingCollector(inner, labeler=labeler, **wrapped)
        yielded = [b.clone() for b in collector]
        collector.shutdown()
    finally:
        srv.close()
    got = per_episode(yielded)
    assert sorted(got) == [(7, e) for e in range(9)]  # none lost, none twice
    assert [b.shape[0] for b in yielded] == [3 * T, 6 * T]  # batch 2's episodes came out with batch 3's
    # each episode's label is the answer the server gave to its own clip
    answered = {_clip_of(r): float(k[3:]) for r, k in zip(srv.requests, kinds) if k.startswith("ok:")}
    n_answered = sum(k.startswith("ok:") for k in kinds[:len(srv.requests)])
    assert n_answered == len(answered) == 9  # each clip answered once
    for batch in yielded:
        for episode in [r for _, r, _ in split_episodes(batch)]:
            key = (int(episode["observation"][0, 0]), int(episode["observation"][0, 1]))
            clip = _episode_clip(episode, labeler)
            assert got[key][1] == pytest.approx(answered[clip])
    assert monitor.rates()["episodes"] == 9
    assert collector.counters["unscored_retries"] == 3 and collector.pending == 0


def _episode_clip(episode, transform) -> tuple:
    """The data URLs the transform sends for a finished episode (what the server saw)."""
    from torchrl_d2r.critics.frames import subsample_indices
    from torchrl_d2r.vlm.openai_backend import encode_image

    frames = torch.cat([episode["critic_pixels"][:1], episode["next", "critic_pixels"]]).numpy()
    idx = subsample_indices(len(frames), transform.critic.num_frames)
    return tuple(encode_image(frames[i]) for i in idx)


def test_a_server_down_for_good_is_an_error_not_a_silent_loss():
    from test_server_backend import FaultServer

    srv = FaultServer(["http:500"] * 1000)
    try:
        labeler = trainer_transform(srv.url, retries=0, concurrency=4)
        collector = EpisodeLabelingCollector(
            make_collector(ClipEnv(1), frames_per_batch=2 * T, total_frames=6 * T), labeler=labeler, max_pending=3)
        with pytest.raises(VLMError, match="4 finished episodes could not be labeled"):
            list(collector)
        assert collector.pending == 4
        collector.shutdown()
        collector = EpisodeLabelingCollector(
            make_collector(ClipEnv(1), frames_per_batch=2 * T, total_frames=2 * T), labeler=labeler)
        with pytest.raises(VLMError, match="2 finished episodes could not be labeled.*even at the end"):
            list(collector)
        collector.shutdown()
    finally:
        srv.close()


# ---- the recipes with several workers, and with Ray -------------------------------------------------

def _recipe(demo_dataset, tmp_path, overrides, *, frames=80):
    """The RLPD recipe (the IBRL repo's TD3 variant: cheap updates) on 20-step episodes, 40-frame batches."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    log_dir = tmp_path / "logs"
    args = [sys.executable, str(root / "recipes" / "rlpd" / "rlpd.py"), "--config-name", "config_td3",
            f"demos.path={demo_dataset}", "env.task=metaworld/coffee-push", "env.max_steps=20", "env.shadows=false",
            f"collector.total_frames={frames}", "collector.frames_per_batch=40", "collector.warmup_episodes=1",
            "optim.updates_per_batch=2", "optim.batch_size=32", "eval.episodes=1", f"eval.every_frames={frames}",
            f"logger.log_dir={log_dir}", f"hydra.run.dir={tmp_path / 'hydra'}", "network.hidden=[32,32]",
            *overrides]
    res = subprocess.run(args, capture_output=True, text=True, cwd=root, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (run,) = [p for p in log_dir.iterdir() if p.is_dir()]
    episodes = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    return episodes, json.loads((run / "summary.json").read_text())


def _check_counts(episodes, summary, n):
    """``n`` episodes logged (the warm-up one included); the trainer's monitor counted each once."""
    assert len(episodes) == n and summary["episodes"] == n and summary["frames"] == 20 * (n - 1)
    neg = sum(not e["success"] for e in episodes)
    fp = sum(e["reward"] > 0.5 and not e["success"] for e in episodes)
    assert summary["fpr"] == pytest.approx(fp / neg if neg else 0.0)


@pytest.mark.slow
def test_recipe_with_worker_processes_counts_every_episode_once(demo_dataset, tmp_path):
    """collector.kind=multi_async with 2 spawned workers, a confusion-model reward computed in the workers: the
    trainer's monitor counts every collected episode (the workers' own monitors are out of its reach)."""
    episodes, summary = _recipe(demo_dataset, tmp_path, ["reward.source=premature", "reward.fp_rate=0.5",
                                                         "collector.kind=multi_async", "collector.num_workers=2"])
    _check_counts(episodes, summary, 5)


@pytest.mark.slow
def test_recipe_labels_in_the_trainer_with_the_tiny_model(demo_dataset, tiny_vlm_path, tmp_path):
    """reward.label_in=trainer with 2 multi_sync workers that load no model: the trainer's critic (the tiny
    random-weight Qwen3-VL: its answers mean nothing) labels every finished episode; all are logged and counted."""
    episodes, summary = _recipe(demo_dataset, tmp_path, [
        "reward.source=vlm", f"reward.critic={tiny_vlm_path}", "reward.label_in=trainer",
        "collector.kind=multi_sync", "collector.num_workers=2"])
    _check_counts(episodes, summary, 5)
    assert all(e["reward"] in (0.0, 1.0) for e in episodes)  # labeled: no nan left


# 25-26 s here (a local Ray instance starts in most of that): under the 30 s that would make it a slow test
@pytest.mark.slow
def test_recipe_runs_with_torchrl_ray_collector(demo_dataset, tmp_path):
    """collector.kind=ray: torchrl's RayCollector on a local Ray instance with 2 remote collectors, 240 frames
    (12 episodes) of the RLPD recipe with a confusion-model reward computed on the Ray workers."""
    pytest.importorskip("ray", reason="the `distributed` extra (ray) is not installed: pip install ray==2.61.0")
    episodes, summary = _recipe(demo_dataset, tmp_path, ["reward.source=strict", "reward.fn_rate=0.5",
                                                         "collector.kind=ray", "collector.num_workers=2"],
                                frames=240)
    _check_counts(episodes, summary, 13)
