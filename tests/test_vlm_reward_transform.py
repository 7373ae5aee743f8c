"""The VLM reward transform, in TorchRL's transform test battery on real MetaWorld envs."""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import Compose, ParallelEnv, RewardSum, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_d2r.critics import VLMSuccessDetector, generic_instruction, resize_frames
from torchrl_d2r.testing import (LastFrameBrightnessBackend, UnscoredBackend, make_brightness_reward_env,
                                 make_pixel_env)
from torchrl_d2r.transforms import VLMRewardTransform
from torchrl_d2r.vlm import VLMError

T = 4


def _critic(backend=None):
    return VLMSuccessDetector(backend or LastFrameBrightnessBackend(), instruction="push the mug", image_size=32)


def _brightness(frame: torch.Tensor) -> float:
    return float(frame.double().mean() / 255.0)


# ---- the five env forms ---------------------------------------------------------------------

def test_single_env_check():
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic()))
    check_env_specs(env)
    env.close()


def test_serial_env_check():
    env = TransformedEnv(SerialEnv(2, [functools.partial(make_pixel_env, T, s) for s in range(2)]),
                         VLMRewardTransform(_critic()))
    check_env_specs(env)
    env.close()


@pytest.mark.slow
def test_parallel_env_check():
    env = TransformedEnv(ParallelEnv(2, [functools.partial(make_pixel_env, T, s) for s in range(2)],
                                     mp_start_method="spawn"), VLMRewardTransform(_critic()))
    check_env_specs(env)
    env.close()


def test_trans_serial_env_check():
    env = SerialEnv(2, [functools.partial(make_brightness_reward_env, T, s) for s in range(2)])
    check_env_specs(env)
    env.close()


@pytest.mark.slow
def test_trans_parallel_env_check():
    env = ParallelEnv(2, [functools.partial(make_brightness_reward_env, T, s) for s in range(2)],
                      mp_start_method="spawn")
    check_env_specs(env)
    td = env.rollout(2 * T, break_when_any_done=False)
    assert td["next", "vlm_scored"].squeeze(-1).nonzero()[:, 1].tolist() == [T - 1, 2 * T - 1] * 2
    env.close()


# ---- behaviour ------------------------------------------------------------------------------

def test_reward_exactly_at_episode_ends_and_gt_untouched():
    base = make_pixel_env(T)
    backend = LastFrameBrightnessBackend()
    env = TransformedEnv(base, VLMRewardTransform(_critic(backend)))
    td = env.rollout(2 * T, break_when_any_done=False)
    scored = td["next", "vlm_scored"].squeeze(-1)
    assert scored.nonzero().flatten().tolist() == [T - 1, 2 * T - 1]
    reward = td["next", "reward"].squeeze(-1)
    for t in range(2 * T):
        if scored[t]:
            p = _brightness(td["next", "critic_pixels"][t])
            assert td["next", "vlm_p_success"][t].item() == pytest.approx(p, abs=1e-6)
            assert reward[t] == float(p > 0.5) and td["next", "vlm_success"][t].item() == (p > 0.5)
        else:
            assert reward[t] == 0 and td["next", "vlm_p_success"][t] == 0
    # the env's own GT success is still there, unchanged
    assert td["next", "success"].dtype == torch.bool and "success" in td["next"].keys()
    # the clip is the whole episode: reset frame + every step's frame, subsampled to 5, last = final obs
    q = backend.queries[0]
    frames = torch.cat([td["critic_pixels"][:1], td["next", "critic_pixels"][:T]]).numpy()
    want = resize_frames(frames[[0, 1, 2, 3, 4]], 32)
    assert len(q.images) == 5 and all(np.array_equal(a, b) for a, b in zip(q.images, want))
    env.close()


def test_a_threshold_on_the_transform_decides_as_the_same_threshold_on_the_critic():
    """``threshold=τ`` on the transform: the rewards and decisions of a critic built with ``threshold=τ``, the shared
    critic left at its own; a threshold that is not a probability is refused."""
    rollouts = {}
    for name, critic, kw in (("transform", _critic(), {"threshold": 0.2}),
                             ("critic", VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="push the mug",
                                                           image_size=32, threshold=0.2), {}),
                             ("default", _critic(), {})):
        env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(critic, **kw))
        torch.manual_seed(0)  # the same random actions, so the same frames, in each rollout
        td = env.rollout(3 * T, break_when_any_done=False)
        rollouts[name] = (td["next", "reward"].squeeze(-1), td["next", "vlm_success"].squeeze(-1),
                          td["next", "vlm_p_success"].squeeze(-1))
        if name == "transform":
            assert critic.threshold == 0.5 and "threshold=0.2" in repr(env.transform)
        env.close()
    for got, want in zip(rollouts["transform"], rollouts["critic"]):
        assert torch.equal(got, want)
    p = rollouts["default"][2]
    assert ((p > 0.2) & (p <= 0.5)).any()  # some episode is decided differently at 0.2 than at 0.5
    assert not torch.equal(rollouts["transform"][0], rollouts["default"][0])
    with pytest.raises(ValueError, match=r"threshold is a probability"):
        VLMRewardTransform(_critic(), threshold=1.5)


def test_envs_finishing_together_are_scored_in_one_backend_call():
    backend = LastFrameBrightnessBackend()
    env = TransformedEnv(SerialEnv(3, [functools.partial(make_pixel_env, T, s) for s in range(3)]),
                         VLMRewardTransform(_critic(backend)))
    td = env.rollout(T, break_when_any_done=False)
    assert backend.stats.calls == 1 and len(backend.queries) == 3
    assert env.transform.stats()["episodes_scored"] == 3
    assert td["next", "vlm_scored"][:, -1].all() and not td["next", "vlm_scored"][:, :-1].any()
    env.close()


def test_partial_reset_clears_only_the_reset_env():
    env = TransformedEnv(SerialEnv(2, [functools.partial(make_pixel_env, 10, s) for s in range(2)]),
                         VLMRewardTransform(_critic()))
    td = env.reset()
    for _ in range(3):
        td = env.step(env.rand_action(td))["next"]
    frames = env.transform._episode_frames
    assert [len(f) for f in frames] == [4, 4]
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    assert [len(f) for f in frames] == [1, 4]
    env.close()


def test_per_step_mode_scores_every_step():
    backend = LastFrameBrightnessBackend()
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic(backend), mode="per_step"))
    td = env.rollout(T)
    assert td["next", "vlm_scored"].all() and backend.stats.calls == T
    assert [len(q.images) for q in backend.queries] == [3, 4, 5, 5]  # clips of 2, 3, 4, 5 frames
    env.close()


def test_compose_with_reward_sum():
    env = TransformedEnv(make_pixel_env(T), Compose(VLMRewardTransform(_critic()), RewardSum()))
    check_env_specs(env)
    td = env.rollout(T)
    assert td["next", "episode_reward"][-1] == td["next", "reward"].sum()
    env.close()


def test_inside_a_collector():
    from torchrl.collectors import Collector

    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic()))
    collector = Collector(env, None, frames_per_batch=2 * T, total_frames=4 * T)
    n = 0
    for batch in collector:
        done = batch["next", "done"].squeeze(-1)
        assert torch.equal(batch["next", "vlm_scored"].squeeze(-1), done)
        assert (batch["next", "reward"].squeeze(-1)[~done] == 0).all()
        n += 1
    collector.shutdown()
    assert n == 2 and env.transform.counters["episodes_scored"] == 4


def test_counters_are_logged_with_a_torchrl_logger(tmp_path):
    from torchrl.record.loggers import CSVLogger

    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic()))
    env.rollout(T)
    logger = CSVLogger("vlm", log_dir=str(tmp_path))
    env.transform.log_stats(logger, step=T)
    env.close()
    logged = {p.stem for p in tmp_path.rglob("*.csv")}
    assert {"vlm_reward/episodes_scored", "vlm_reward/backend_calls"} <= {f"vlm_reward/{n}" for n in logged}
    text = next(tmp_path.rglob("episodes_scored.csv")).read_text()
    assert text.strip().endswith("1.0")


@pytest.mark.parametrize("rb_type", [ReplayBuffer, TensorDictReplayBuffer])
def test_relabels_replay_buffer_samples_of_whole_episodes(rb_type):
    """The same clips give the same rewards on the env path and the replay-buffer path."""
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic()))
    episodes = env.rollout(2 * T, break_when_any_done=False).reshape(2, T)
    env.close()
    online_reward = episodes["next", "reward"].clone()
    online_p = episodes["next", "vlm_p_success"].clone()
    stored = episodes.exclude(("next", "vlm_p_success"), ("next", "vlm_success"), ("next", "vlm_scored"),
                              "vlm_p_success", "vlm_success", "vlm_scored")
    stored["next", "reward"].zero_()
    rb = rb_type(storage=LazyTensorStorage(4), batch_size=2, sampler=SamplerWithoutReplacement())
    rb.append_transform(VLMRewardTransform(_critic()))
    rb.extend(stored)
    sample = rb.sample()  # both episodes, in some order
    relabeled = sample["next", "reward"]
    assert sorted(relabeled[:, -1, 0].tolist()) == sorted(online_reward[:, -1, 0].tolist())
    assert sorted(sample["next", "vlm_p_success"][:, -1, 0].tolist()) == pytest.approx(
        sorted(online_p[:, -1, 0].tolist()))
    assert (relabeled[:, :-1] == 0).all() and sample["next", "vlm_scored"][:, -1].all()


def test_unscored_clips_raise_or_are_marked_never_zero():
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic(UnscoredBackend())))
    with pytest.raises(VLMError, match="could not be scored: scripted server failure"):
        env.rollout(T)
    env.close()
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic(UnscoredBackend()), on_unscored="mark"))
    td = env.rollout(T)
    env.close()
    assert torch.isnan(td["next", "reward"][-1]).all() and not td["next", "vlm_scored"][-1]
    assert env.transform.stats()["unscored"] == 1


def test_bad_arguments_and_missing_key():
    with pytest.raises(ValueError, match="mode must be"):
        VLMRewardTransform(_critic(), mode="sometimes")
    with pytest.raises(ValueError, match="no instruction"):
        VLMRewardTransform(VLMSuccessDetector(LastFrameBrightnessBackend()))
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(_critic(), in_keys=["no_such_camera"]))
    with pytest.raises(KeyError, match="no_such_camera"):
        env.reset()
    env.close()


# ---- the tiny real-architecture model on real MetaWorld pixels -------------------------------

@pytest.mark.slow
def test_tiny_vlm_reward_on_metaworld_single_and_parallel(tiny_vlm):
    critic = VLMSuccessDetector(tiny_vlm, instruction=generic_instruction("push a mug under a coffee machine"))
    env = TransformedEnv(make_pixel_env(T), VLMRewardTransform(critic))
    td = env.rollout(T)
    env.close()
    assert td["next", "vlm_scored"].squeeze(-1).tolist() == [False] * (T - 1) + [True]
    assert 0 < td["next", "vlm_p_success"][-1].item() < 1
    penv = TransformedEnv(ParallelEnv(2, [functools.partial(make_pixel_env, T, s) for s in range(2)],
                                      mp_start_method="spawn"), VLMRewardTransform(critic))
    before = tiny_vlm.stats.calls
    td = penv.rollout(T)
    penv.close()
    assert tiny_vlm.stats.calls == before + 1  # both envs' episodes in one backend call
    assert td["next", "vlm_scored"][:, -1].all() and not td["next", "vlm_scored"][:, :-1].any()


def test_render_on_demand_gives_the_same_reward_as_rendering_every_frame():
    """Issue 7 §4: with critic_frames = the 5 frame indices the episode-end reward model reads, the env renders
    its camera only there; the clips sent (hence the reward) are identical to rendering every frame."""
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.frame_indices import subsample_indices
    from torchrl_d2r.transforms import VLMRewardTransform

    rollouts, backends = [], []
    torch.manual_seed(0)
    actions = torch.rand(8, 4) * 2 - 1
    for frames in ("all", subsample_indices(8 + 1, 5)):
        backend = LastFrameBrightnessBackend()
        env = TransformedEnv(make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=8,
                                      seed=3, critic_frames=frames),
                             VLMRewardTransform(VLMSuccessDetector(backend, instruction="push", image_size=32)))
        td = env.reset()
        steps = []
        for a in actions:
            td["action"] = a
            td, nxt = env.step_and_maybe_reset(td)
            steps.append(td["next"])
        rollouts.append(torch.stack(steps))
        backends.append(backend)
        env.close()
    everything, on_demand = rollouts
    (query_all,), (query_od,) = backends[0].queries, backends[1].queries
    assert len(query_all.images) == len(query_od.images) == 5
    for a, b in zip(query_all.images, query_od.images):
        np.testing.assert_array_equal(a, b)
    torch.testing.assert_close(on_demand["reward"], everything["reward"])
    rendered = {t - 1 for t in subsample_indices(9, 5) if t > 0}  # next-frame t is step index t - 1
    blank = [i for i in range(8) if not on_demand["critic_pixels"][i].any()]
    assert blank == sorted(set(range(8)) - rendered)
    spec_env = make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=8,
                        critic_frames=subsample_indices(9, 5))
    check_env_specs(spec_env)
    spec_env.close()


def test_critic_frames_episode_end_is_a_deprecated_spelling_of_the_indices():
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.frame_indices import subsample_indices

    with pytest.warns(DeprecationWarning, match=r"critic_frames='episode_end'\) is deprecated"):
        env = make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=8,
                       critic_frames="episode_end", critic_num_frames=3)
    assert env._critic_steps == frozenset(subsample_indices(9, 3))
    env.close()
    with pytest.raises(ValueError, match="critic_num_frames only goes with"):
        make_env("metaworld/coffee-push", critic_pixels=True, max_steps=8, critic_frames=(0, 8), critic_num_frames=2)


def test_per_step_rewards_on_an_on_demand_env_are_an_error():
    from torchrl.envs import TransformedEnv

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.transforms import VLMRewardTransform

    env = TransformedEnv(make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=8, seed=0,
                                  critic_frames=(0, 2, 4, 6, 8)),
                         VLMRewardTransform(VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="push",
                                                               image_size=32), mode="per_step"))
    with pytest.raises(ValueError, match="critic_frames='all'"):
        env.rollout(3)
    env.close()


class _SureAnswerBackend(LastFrameBrightnessBackend):
    """A test double answering "Sure" (not a digit) with P("1") = 0.95 renormalized over the two answers."""

    def _score(self, queries):
        from torchrl_d2r.vlm import ScoreResult

        self.queries.extend(queries)
        return [ScoreResult(p1=0.95, p0_raw=0.01, p1_raw=0.19, answer="Sure") for _ in queries]


@pytest.mark.parametrize("rule, paid", [("official", 0.0), ("renormalize", 1.0)])
def test_a_malformed_answer_is_no_success_under_official_and_the_monitor_counts_it(rule, paid):
    from torchrl_d2r.transforms import RewardHackingMonitor

    critic = VLMSuccessDetector(_SureAnswerBackend(), instruction="push the mug", image_size=32, answer_rule=rule)
    env = TransformedEnv(make_pixel_env(T), Compose(VLMRewardTransform(critic), RewardHackingMonitor()))
    check_env_specs(env)
    td = env.rollout(T)
    env.close()
    assert td["next", "reward"][-1].item() == paid and td["next", "vlm_success"][-1].item() == bool(paid)
    assert td["next", "vlm_scored"][-1].item()  # answered: a reward, not a nan
    malformed = rule == "official"
    assert td["next", "vlm_malformed"][-1].item() is malformed and not td["next", "vlm_malformed"][:-1].any()
    transform, monitor = env.transform[0], env.transform[1]
    assert transform.stats()["malformed"] == int(malformed) and transform.stats()["backend_malformed"] >= 1
    assert monitor.rates()["malformed"] == int(malformed) and monitor.rates()["episodes"] == 1
